(function () {
  "use strict";
  function tf(v, lg) { return lg ? (v > 0 ? Math.log10(v) : NaN) : v; }
  function fmt(v) {
    var a = Math.abs(v);
    if (a === 0) return "0";
    return (a >= 1e-4 && a < 1e5) ? String(+v.toPrecision(4)) : v.toExponential(0);
  }
  function ticks(lo, hi, lg) {
    var out = [], k, m, e, step, p10, n;
    if (lg) {
      var span = hi - lo, subs = span < 1.2 ? [1, 2, 3, 5] : (span < 3 ? [1, 2, 5] : [1]);
      var every = span > 8 ? Math.ceil(span / 8) : 1;
      for (e = Math.floor(lo); e <= Math.ceil(hi); e++) {
        if (((e % every) + every) % every) continue;
        for (k = 0; k < subs.length; k++) {
          m = Math.log10(subs[k]) + e;
          if (m >= lo && m <= hi) out.push([m, fmt(subs[k] * Math.pow(10, e))]);
        }
      }
      if (out.length < 2) return ticks(Math.pow(10, lo), Math.pow(10, hi), false)
        .map(function (t) { return [Math.log10(t[2]), t[1]]; }).filter(function (t) { return isFinite(t[0]); });
      return out;
    }
    step = (hi - lo) / 6; p10 = Math.pow(10, Math.floor(Math.log10(step)));
    n = step / p10; step = (n < 1.5 ? 1 : n < 3.5 ? 2 : n < 7.5 ? 5 : 10) * p10;
    for (m = Math.ceil(lo / step) * step; m <= hi + 1e-9 * step; m += step) out.push([m, fmt(m), m]);
    return out;
  }
  function extent(spec, axis, lg) {
    var lo = Infinity, hi = -Infinity;
    spec.series.forEach(function (se) {
      var keys = axis === "x" ? ["x"] : (se.kind === "band" ? ["low", "high"] : ["y"]);
      keys.forEach(function (key) {
        (se[key] || []).forEach(function (v) {
          var t = v === null ? NaN : tf(v, lg);
          if (isFinite(t)) { lo = Math.min(lo, t); hi = Math.max(hi, t); }
        });
      });
    });
    if (!isFinite(lo)) { lo = 0; hi = 1; }
    if (hi === lo) { lo -= 0.5; hi += 0.5; }
    var pad = 0.08 * (hi - lo);
    return [lo - pad, hi + pad];
  }
  function setup(cv) {
    var spec = JSON.parse(document.getElementById(cv.getAttribute("data-spec")).textContent);
    var home = { x: extent(spec, "x", spec.xlog), y: extent(spec, "y", spec.ylog) };
    var view = { x: home.x.slice(), y: home.y.slice() };
    var M = { l: 70, r: 16, t: 28, b: 46 };
    var ctx = cv.getContext("2d"), W = 0, H = 0;
    function px(v) { return M.l + (tf(v, spec.xlog) - view.x[0]) / (view.x[1] - view.x[0]) * (W - M.l - M.r); }
    function py(v) { return H - M.b - (tf(v, spec.ylog) - view.y[0]) / (view.y[1] - view.y[0]) * (H - M.t - M.b); }
    function draw() {
      var dpr = window.devicePixelRatio || 1, r = cv.getBoundingClientRect();
      W = r.width; H = r.height;
      cv.width = Math.round(W * dpr); cv.height = Math.round(H * dpr);
      ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
      ctx.clearRect(0, 0, W, H);
      ctx.font = "12px sans-serif"; ctx.fillStyle = "#222"; ctx.strokeStyle = "#ccc"; ctx.lineWidth = 1;
      ctx.textAlign = "center";
      ticks(view.x[0], view.x[1], spec.xlog).forEach(function (t) {
        var x = M.l + (t[0] - view.x[0]) / (view.x[1] - view.x[0]) * (W - M.l - M.r);
        ctx.beginPath(); ctx.moveTo(x, M.t); ctx.lineTo(x, H - M.b); ctx.stroke();
        ctx.fillText(t[1], x, H - M.b + 15);
      });
      ctx.textAlign = "right";
      ticks(view.y[0], view.y[1], spec.ylog).forEach(function (t) {
        var y = H - M.b - (t[0] - view.y[0]) / (view.y[1] - view.y[0]) * (H - M.t - M.b);
        ctx.beginPath(); ctx.moveTo(M.l, y); ctx.lineTo(W - M.r, y); ctx.stroke();
        ctx.fillText(t[1], M.l - 5, y + 4);
      });
      ctx.save(); ctx.beginPath(); ctx.rect(M.l, M.t, W - M.l - M.r, H - M.t - M.b); ctx.clip();
      spec.series.forEach(function (se) {
        var i, x, y, on = false, xs = se.x || [];
        ctx.globalAlpha = se.alpha; ctx.strokeStyle = se.color; ctx.fillStyle = se.color; ctx.lineWidth = se.width;
        if (se.kind === "band") {
          var up = [], dn = [];
          for (i = 0; i < xs.length; i++) {
            x = px(xs[i]); var a = py(se.low[i]), b = py(se.high[i]);
            if (isFinite(x) && isFinite(a) && isFinite(b)) { up.push([x, b]); dn.push([x, a]); }
          }
          if (up.length > 1) {
            ctx.beginPath(); ctx.moveTo(up[0][0], up[0][1]);
            up.concat(dn.reverse()).forEach(function (q) { ctx.lineTo(q[0], q[1]); });
            ctx.closePath(); ctx.fill();
          }
        } else if (se.kind === "points") {
          for (i = 0; i < xs.length; i++) {
            x = px(xs[i]); y = py(se.y[i]);
            if (!isFinite(x) || !isFinite(y)) continue;
            if (se.low && se.high) {
              var lo = py(se.low[i]), hi = py(se.high[i]);
              if (isFinite(lo) && isFinite(hi)) { ctx.lineWidth = 1; ctx.beginPath(); ctx.moveTo(x, lo); ctx.lineTo(x, hi); ctx.stroke(); }
            }
            ctx.beginPath(); ctx.arc(x, y, se.width, 0, 2 * Math.PI); ctx.fill();
          }
        } else {
          ctx.beginPath();
          for (i = 0; i < xs.length; i++) {
            x = px(xs[i]); y = py(se.y[i]);
            if (!isFinite(x) || !isFinite(y)) { on = false; continue; }
            if (on) ctx.lineTo(x, y); else ctx.moveTo(x, y);
            on = true;
          }
          ctx.stroke();
        }
      });
      ctx.globalAlpha = 1; ctx.setLineDash([5, 4]); ctx.lineWidth = 1.2;
      spec.vlines.forEach(function (v) {
        var x = px(v[0]); if (!isFinite(x)) return;
        ctx.strokeStyle = v[2]; ctx.beginPath(); ctx.moveTo(x, M.t); ctx.lineTo(x, H - M.b); ctx.stroke();
      });
      spec.hlines.forEach(function (v) {
        var y = py(v[0]); if (!isFinite(y)) return;
        ctx.strokeStyle = v[2]; ctx.beginPath(); ctx.moveTo(M.l, y); ctx.lineTo(W - M.r, y); ctx.stroke();
      });
      ctx.setLineDash([]); ctx.restore();
      ctx.strokeStyle = "#444"; ctx.strokeRect(M.l, M.t, W - M.l - M.r, H - M.t - M.b);
      ctx.textAlign = "center"; ctx.font = "13px sans-serif";
      ctx.fillText(spec.xlabel, M.l + (W - M.l - M.r) / 2, H - 10);
      ctx.fillText(spec.title, M.l + (W - M.l - M.r) / 2, 18);
      ctx.save(); ctx.translate(16, M.t + (H - M.t - M.b) / 2); ctx.rotate(-Math.PI / 2);
      ctx.fillText(spec.ylabel, 0, 0); ctx.restore();
      var items = spec.series.filter(function (se) { return se.legend; })
        .map(function (se) { return [se.label, se.color, se.alpha]; })
        .concat(spec.vlines.concat(spec.hlines).map(function (v) { return [v[1], v[2], 1]; }));
      ctx.font = "11px sans-serif"; ctx.textAlign = "left";
      var lw = 0; items.forEach(function (it) { lw = Math.max(lw, ctx.measureText(it[0]).width); });
      var lx = W - M.r - lw - 34, ly = M.t + 6;
      ctx.fillStyle = "rgba(255,255,255,0.85)"; ctx.fillRect(lx - 4, ly - 2, lw + 34, 16 * items.length + 4);
      items.forEach(function (it, k) {
        ctx.globalAlpha = Math.max(it[2], 0.4); ctx.fillStyle = it[1]; ctx.fillRect(lx, ly + 16 * k + 5, 20, 4);
        ctx.globalAlpha = 1; ctx.fillStyle = "#222"; ctx.fillText(it[0], lx + 26, ly + 16 * k + 11);
      });
      cv.setAttribute("data-view", JSON.stringify(view));
    }
    function zoom(cx, cy, f) {
      var fx = (cx - M.l) / (W - M.l - M.r), fy = 1 - (cy - M.t) / (H - M.t - M.b);
      [["x", fx], ["y", fy]].forEach(function (p) {
        var a = view[p[0]], c = a[0] + p[1] * (a[1] - a[0]);
        view[p[0]] = [c - (c - a[0]) * f, c + (a[1] - c) * f];
      });
      draw();
    }
    cv.addEventListener("wheel", function (ev) {
      ev.preventDefault();
      var r = cv.getBoundingClientRect();
      zoom(ev.clientX - r.left, ev.clientY - r.top, ev.deltaY < 0 ? 1 / 1.25 : 1.25);
    }, { passive: false });
    var drag = null;
    cv.addEventListener("pointerdown", function (ev) { drag = [ev.clientX, ev.clientY, view.x.slice(), view.y.slice()]; cv.setPointerCapture(ev.pointerId); });
    cv.addEventListener("pointermove", function (ev) {
      if (!drag) return;
      var dx = (ev.clientX - drag[0]) / (W - M.l - M.r) * (drag[2][1] - drag[2][0]);
      var dy = (ev.clientY - drag[1]) / (H - M.t - M.b) * (drag[3][1] - drag[3][0]);
      view.x = [drag[2][0] - dx, drag[2][1] - dx]; view.y = [drag[3][0] + dy, drag[3][1] + dy];
      draw();
    });
    cv.addEventListener("pointerup", function () { drag = null; });
    cv.addEventListener("dblclick", function () { view = { x: home.x.slice(), y: home.y.slice() }; draw(); });
    cv.iplotZoom = zoom;
    window.addEventListener("resize", draw);
    draw();
  }
  document.querySelectorAll("canvas.iplot").forEach(setup);
})();
