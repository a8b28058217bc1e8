"""labframe.cli's policy, for every command of microrheo, calib and chainshape.

* a results folder is refused without ``--overwrite`` (one line, exit 2, nothing changed);
  with it, the previous record's outputs that the new command does not write are removed;
* an output that cannot be written is one line naming the path and the cause, exit 2,
  nothing partial;
* ``--quiet`` / ``--verbose``, warnings once; ``-o`` with ``--out`` and ``--output`` everywhere.

Each CLI is exercised through a fast real command (``microrheo track`` of a features table,
``calib diameter``, ``chainshape sim examples``); the frame's rules that need a command of a
given shape (``--resume``, its own ``--overwrite``, a command running commands) use small
fake command modules.
"""

from __future__ import annotations

import errno
import json
import os
import sys
import tempfile
import types
import warnings
from pathlib import Path

import pytest

import calib.cli
import chainshape.cli
import microrheo.cli
from calib.synthetic import chain_table
from labframe.cli import OUTPUT_DESTS, build_parser, leaf_commands, run_cli
from labframe.errors import InputError, OutputError
from labframe.logs import NORMAL, verbosity
from labframe.records import build_record, staged_output, write_record
from microrheo.synthetic import newtonian_trajectories

CLIS = {"microrheo": microrheo.cli, "calib": calib.cli, "chainshape": chainshape.cli}


# --------------------------------------------------------------------------- inputs


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    """A features table (microrheo track) and a chain table (calib diameter)."""
    d = tmp_path_factory.mktemp("policy_inputs")
    tr = newtonian_trajectories(
        n_particles=16,
        n_frames=40,
        frame_interval_s=0.01,
        bead_radius_um=0.5,
        viscosity_Pa_s=0.01,
        temperature_K=295.0,
        seed=1,
    )
    # features in pixels (0.1 um/px), beads 10 um apart: linking is unambiguous
    feat = tr.assign(x=tr.x_um / 0.1 + 100.0 * tr.particle, y=tr.y_um / 0.1)
    feat[["frame", "x", "y"]].to_csv(d / "features.csv", index=False)
    chain_table(bead_diameter_um=1.48, bead_sd_um=0.1, n_chains=25, seed=1).to_csv(
        d / "chains.csv", index=False
    )
    return {"features": d / "features.csv", "chains": d / "chains.csv"}


def _argv(cli: str, inputs: dict[str, Path], out: Path | str, *extra: str) -> list[str]:
    """A fast real command of each CLI writing into ``out``."""
    if cli == "microrheo":
        cmd = ["track", str(inputs["features"]), "--search-range-um", "0.5"]
        cmd += ["--pixel-size-um", "0.1", "--frame-interval-s", "0.01"]
    elif cli == "calib":
        cmd = ["diameter", str(inputs["chains"])]
    else:
        cmd = ["sim", "examples"]
    return [*cmd, "-o", str(out), *extra]


def _run(cli: str, argv: list[str]) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the plausibility warnings of tiny inputs
        return CLIS[cli].main(argv)


def _snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file below ``folder`` (hidden ones too) with its bytes and mtime."""
    return {
        str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.strip().splitlines() if ": error: " in ln]


# --------------------------------------------------------------------------- options everywhere


@pytest.mark.parametrize("cli", sorted(CLIS))
def test_every_command_has_o_out_output_overwrite_quiet_verbose(cli):
    parser = build_parser(cli, "", CLIS[cli].COMMAND_MODULES)
    leaves = leaf_commands(parser)
    with_out = 0
    for path, leaf in leaves.items():
        opts = leaf._option_string_actions
        assert {"-q", "--quiet", "-v", "--verbose"} <= set(opts), path
        out = [a for a in leaf._actions if a.option_strings and a.dest in OUTPUT_DESTS]
        if not out:
            continue
        with_out += 1
        # one option, three spellings: the same argparse action
        assert opts["-o"] is opts["--out"] is opts["--output"] is out[0], path
        if not leaf.get_default("resumes_in_place"):
            assert "--overwrite" in opts, path
    # every command but `calib params show` writes into an output folder
    assert with_out == len(leaves) - (cli == "calib")


def test_out_and_output_are_the_same_option(inputs, tmp_path):
    assert _run("calib", ["diameter", str(inputs["chains"]), "--out", str(tmp_path / "a")]) == 0
    assert (tmp_path / "a" / "record.json").is_file()
    argv = _argv("microrheo", inputs, tmp_path / "b")
    argv[argv.index("-o")] = "--output"
    assert _run("microrheo", argv) == 0
    assert (tmp_path / "b" / "tracks.csv").is_file()


# --------------------------------------------------------------------------- results folders


@pytest.mark.parametrize("cli", sorted(CLIS))
def test_a_results_folder_is_refused_without_overwrite(cli, inputs, tmp_path, capsys):
    out = tmp_path / "out"
    assert _run(cli, _argv(cli, inputs, out)) == 0
    assert "held results" not in capsys.readouterr().err  # a fresh folder: nothing to say
    before = _snapshot(out)
    assert _run(cli, _argv(cli, inputs, out)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"{cli} ")
    assert "already holds results of" in err[0]
    assert "--overwrite" in err[0]
    assert _snapshot(out) == before  # nothing changed, not even a file's time
    assert _run(cli, _argv(cli, inputs, out, "--overwrite")) == 0
    assert "held results of" in capsys.readouterr().err
    rec = json.loads((out / "record.json").read_text())
    assert sorted(p.name for p in out.iterdir()) == sorted([*rec["outputs"], "record.json"])


def test_only_user_files_count_hidden_checkpoints_do_not(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    (out / ".microrheo-track-checkpoint").mkdir(parents=True)
    (out / ".microrheo-track-checkpoint" / "0.csv").write_text("frame,x,y\n")
    (out / "empty_folder").mkdir()
    assert _run("calib", _argv("calib", inputs, out)) == 0  # hidden / empty: not results
    capsys.readouterr()
    other = tmp_path / "other"
    (other / "sub").mkdir(parents=True)
    (other / "sub" / "notes.txt").write_text("my notes")
    assert _run("calib", _argv("calib", inputs, other)) == 2
    assert "already holds files (sub/)" in capsys.readouterr().err
    assert _run("calib", _argv("calib", inputs, other, "--overwrite")) == 0
    assert (other / "sub" / "notes.txt").read_text() == "my notes"  # not the record's: kept


def test_overwrite_removes_only_the_stale_outputs_of_the_previous_record(inputs, tmp_path, capsys):
    """``microrheo track`` into an old ``run`` folder: no stale summary.json beside new tracks."""
    run = tmp_path / "run"
    run.mkdir()
    old = ["tracks.csv", "drift.csv", "msd.csv", "summary.json", "plots/msd.png"]
    (run / "plots").mkdir()
    for name in old:
        (run / name).write_text("old\n")
    (run / "notes.txt").write_text("the user's own file\n")
    feat = run / "features.csv"  # the new command's input, listed as an old output too
    feat.write_bytes(inputs["features"].read_bytes())
    rec = build_record("microrheo run", results={"outputs": [*old, "features.csv", "../x.csv"]})
    (run / "record.json").write_text(json.dumps(rec))
    (tmp_path / "x.csv").write_text("outside the folder\n")
    argv = _argv("microrheo", inputs, run)
    argv[1] = str(feat)
    assert _run("microrheo", argv) == 2
    assert "'microrheo run'" in capsys.readouterr().err
    assert _run("microrheo", [*argv, "--overwrite"]) == 0
    err = capsys.readouterr().err
    left = sorted(str(p.relative_to(run)) for p in run.rglob("*"))
    # msd.csv, summary.json, plots/msd.png (and the emptied plots/) are gone; the input, the
    # user's file and the file outside the folder stay
    assert left == ["drift.csv", "features.csv", "notes.txt", "record.json", "tracks.csv"]
    assert (tmp_path / "x.csv").exists()
    assert (run / "tracks.csv").read_text() != "old\n"
    assert "3 file(s) of the previous record" in err
    assert "summary.json" in err
    assert "notes.txt" in err  # named as staying, not described by the new record
    assert json.loads((run / "record.json").read_text())["command"] == "microrheo track"


def test_resume_is_named_and_exempt(tmp_path, capsys):
    out = tmp_path / "sim"
    out.mkdir()
    (out / "checkpoint.npz").write_bytes(b"state")
    (out / "record.json").write_text(json.dumps({"command": "chainshape sim run"}))
    before = _snapshot(out)
    assert chainshape.cli.main(["sim", "run", str(tmp_path / "cfg.json"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--resume" in err
    assert "--overwrite" in err
    assert _snapshot(out) == before
    # a hidden checkpoint of a command with --resume counts: a rerun would discard it
    c = tmp_path / "contours"
    (c / ".contour-checkpoint").mkdir(parents=True)
    (c / ".contour-checkpoint" / "frame_0000.npz").write_bytes(b"frame")
    assert chainshape.cli.main(["contour", str(tmp_path / "s.tif"), "-o", str(c)]) == 2
    err = capsys.readouterr().err
    assert "already holds files (.contour-checkpoint/)" in err
    assert "--resume" in err
    assert (c / ".contour-checkpoint" / "frame_0000.npz").exists()


def _fake_cli(monkeypatch, register, name="_policy_cmds"):
    mod = types.ModuleType(name)
    mod.register = register
    monkeypatch.setitem(sys.modules, name, mod)
    return lambda argv: run_cli("tool", "fake commands", [name], argv)


def _write_cmd(args) -> int:
    with staged_output(args.out) as stage:
        (stage / f"{args.name}.txt").write_text(args.name)
        write_record(stage, "tool write")
    return 0


def test_resume_in_place_and_own_overwrite_are_left_to_the_command(monkeypatch, tmp_path, capsys):
    def register(sub):
        p = sub.add_parser("resume")
        p.add_argument("-o", dest="out", required=True)
        p.add_argument("--resume", action="store_true")
        p.set_defaults(func=_write_cmd, name="r")
        p = sub.add_parser("sweep")
        p.add_argument("-o", "--out", required=True)
        p.set_defaults(func=_write_cmd, name="s", resumes_in_place=True)
        p = sub.add_parser("merge")
        p.add_argument("-o", "--output", dest="out", required=True)
        p.add_argument("--overwrite", action="store_true", help="its own meaning")
        p.set_defaults(func=_write_cmd, name="m")

    tool = _fake_cli(monkeypatch, register)
    for cmd in ("resume", "sweep", "merge"):
        out = str(tmp_path / cmd)
        assert tool([cmd, "-o", out]) == 0
    assert tool(["resume", "-o", str(tmp_path / "resume")]) == 2
    assert tool(["resume", "-o", str(tmp_path / "resume"), "--resume"]) == 0
    assert tool(["sweep", "-o", str(tmp_path / "sweep")]) == 0  # reruns resume by design
    assert tool(["merge", "-o", str(tmp_path / "merge")]) == 0  # it owns --overwrite
    assert "held results" in capsys.readouterr().err  # ... and the frame says what it replaced


def test_a_command_running_commands_into_its_own_folder(monkeypatch, tmp_path, capsys):
    """As ``chainshape demo`` runs ``chainshape contour`` into DEMO/contours."""

    def demo(args) -> int:
        for name in ("a", "b"):
            assert tool(["write", "-o", str(Path(args.out) / name), "--name", name]) == 0
        if args.outside:  # a folder that is not the outer command's: checked as usual
            return tool(["write", "-o", args.outside, "--name", "x"])
        return 0

    def register(sub):
        p = sub.add_parser("write")
        p.add_argument("-o", "--out", required=True)
        p.add_argument("--name", default="w")
        p.set_defaults(func=_write_cmd)
        p = sub.add_parser("demo")
        p.add_argument("-o", "--out", required=True)
        p.add_argument("--outside")
        p.set_defaults(func=demo)

    tool = _fake_cli(monkeypatch, register)
    d = tmp_path / "demo"
    assert tool(["demo", "-o", str(d)]) == 0
    (d / "a" / "stale.txt").write_text("x")
    rec = json.loads((d / "a" / "record.json").read_text())
    rec["outputs"].append("stale.txt")
    (d / "a" / "record.json").write_text(json.dumps(rec))
    capsys.readouterr()
    assert tool(["demo", "-o", str(d)]) == 2  # refused by the outer check; nothing ran
    assert (d / "a" / "stale.txt").exists()
    assert tool(["demo", "-o", str(d), "--overwrite"]) == 0  # the inner ones inherit it
    assert not (d / "a" / "stale.txt").exists()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "keep.txt").write_text("k")
    capsys.readouterr()
    outside = ["demo", "-o", str(d), "--overwrite", "--outside", str(tmp_path / "elsewhere")]
    assert tool(outside) == 2
    assert "elsewhere: already holds files" in capsys.readouterr().err


def test_overwrite_keeps_what_the_new_command_read(monkeypatch, tmp_path):
    """As ``calib report -o STEP --overwrite STEP``: the old outputs it read from stay."""

    def report(args) -> int:
        with staged_output(args.out) as stage:
            (stage / "report.html").write_text("<p>report</p>")
            write_record(stage, "tool report", inputs={"steps": Path(args.out) / "step"})
        return 0

    def register(sub):
        p = sub.add_parser("report")
        p.add_argument("-o", "--out", required=True)
        p.set_defaults(func=report)

    tool = _fake_cli(monkeypatch, register)
    out = tmp_path / "out"
    (out / "step").mkdir(parents=True)
    (out / "step" / "result.json").write_text("{}")
    (out / "curve.csv").write_text("x\n")
    rec = build_record("tool step", outputs=["step/result.json", "curve.csv"])
    (out / "record.json").write_text(json.dumps(rec))
    assert tool(["report", "-o", str(out), "--overwrite"]) == 0
    assert (out / "step" / "result.json").exists()  # inside an input of the new record
    assert not (out / "curve.csv").exists()


# --------------------------------------------------------------------------- writing fails


def test_staged_output_names_the_published_file_of_a_failed_write(tmp_path):
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # no file named (a library's write)
    with pytest.raises(OutputError) as info, staged_output(tmp_path / "a"):
        raise full
    assert str(info.value) == f"cannot write {tmp_path / 'a'}: No space left on device"
    with pytest.raises(OutputError) as info, staged_output(tmp_path / "b") as stage:
        raise PermissionError(errno.EACCES, "Permission denied", str(stage / "fig.png"))
    assert str(info.value) == f"cannot write {tmp_path / 'b' / 'fig.png'}: Permission denied"
    with pytest.raises(FileNotFoundError), staged_output(tmp_path / "c"):
        open(tmp_path / "missing-input.csv")  # reading an input: not an error of writing
    assert list(tmp_path.iterdir()) == []  # each folder the calls created is removed again


@pytest.mark.parametrize("cli", sorted(CLIS))
def test_an_output_folder_under_a_file_is_one_line(cli, inputs, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    out = afile / "out"
    assert _run(cli, _argv(cli, inputs, out)) == 2
    err = capsys.readouterr().err
    lines = _error_lines(err)
    assert lines == [f"{lines[0].split(': error: ')[0]}: error: cannot write {out}: {afile} is "
                     "a file, not a folder"]  # fmt: skip
    assert "Traceback" not in err
    assert afile.read_text() == "not a folder"


def test_an_output_folder_in_proc_is_one_line(inputs, capsys):
    if not Path("/proc/self").is_dir():
        pytest.skip("no /proc on this system")
    out = "/proc/labframe-policy-test/out"
    assert _run("calib", _argv("calib", inputs, out)) == 2
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1
    assert lines[0].startswith(f"calib diameter: error: cannot write {out}: ")


def _failing(monkeypatch, out: Path, how: str):
    """Make writing below ``out`` fail: a full disk at fsync, or a refused rename."""
    if how == "disk full":
        real = os.fsync
        target = os.path.abspath(out)

        def fsync(fd):
            if os.path.realpath(f"/proc/self/fd/{fd}").startswith(target):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return real(fd)

        monkeypatch.setattr(os, "fsync", fsync)
        return "No space left on device"
    real_replace = os.replace

    def replace(src, dst, *a, **k):
        if os.path.abspath(dst).startswith(os.path.abspath(out)):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(src), None, dst)
        return real_replace(src, dst, *a, **k)

    monkeypatch.setattr(os, "replace", replace)
    return "Permission denied"


@pytest.mark.parametrize("how", ["disk full", "permission denied"])
@pytest.mark.parametrize("cli", sorted(CLIS))
def test_writing_fails_one_line_exit_2_nothing_partial(cli, how, inputs, tmp_path, monkeypatch,
                                                       capsys):  # fmt: skip
    if how == "disk full" and not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc/self/fd to tell which file an fsync is for")
    out = tmp_path / "out"
    cause = _failing(monkeypatch, out, how)
    assert _run(cli, _argv(cli, inputs, out)) == 2
    err = capsys.readouterr().err
    lines = _error_lines(err)
    assert len(lines) == 1
    assert "Traceback" not in err
    prefix = f"error: cannot write {out}{os.sep}"
    assert prefix in lines[0]
    assert lines[0].endswith(f": {cause}")
    named = lines[0].split(prefix)[1].split(":")[0]
    assert not named.startswith(".")  # the published file, not a staging or temporary file
    assert not out.exists()  # created by the command, removed again: nothing partial
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_failed_publish_puts_the_previous_results_back(inputs, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    assert _run("calib", _argv("calib", inputs, out)) == 0
    before = _snapshot(out)
    real_replace = os.replace
    calls = []

    def replace(src, dst, *a, **k):
        # the second file moved from the staging folder into OUT fails
        if ".staging-" in str(src) and Path(dst).parent == out:
            calls.append(dst)
            if len(calls) == 2:
                raise OSError(errno.EIO, os.strerror(errno.EIO), str(src), None, str(dst))
        return real_replace(src, dst, *a, **k)

    monkeypatch.setattr(os, "replace", replace)
    assert _run("calib", _argv("calib", inputs, out, "--overwrite")) == 2
    lines = _error_lines(capsys.readouterr().err)
    assert lines == [f"calib diameter: error: cannot write {calls[1]}: {os.strerror(errno.EIO)}"]
    after = _snapshot(out)
    assert {k: v[0] for k, v in after.items()} == {k: v[0] for k, v in before.items()}


def test_a_read_only_file_system_is_found_before_the_command_runs(inputs, tmp_path, monkeypatch,
                                                                   capsys):  # fmt: skip
    real = tempfile.mkstemp

    def mkstemp(*a, dir=None, **k):
        if dir is not None and os.path.abspath(dir).startswith(str(tmp_path)):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dir))
        return real(*a, dir=dir, **k)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    out = tmp_path / "out"
    assert _run("microrheo", _argv("microrheo", inputs, out)) == 2
    cap = capsys.readouterr()
    assert _error_lines(cap.err) == [
        f"microrheo track: error: cannot write {out}: Read-only file system"
    ]
    assert "features located" not in cap.out  # refused before any tracking
    assert not out.exists()


def test_a_failed_command_leaves_no_empty_folder_it_made(monkeypatch, tmp_path):
    def fail(args):
        Path(args.out).mkdir()  # as `chainshape demo` and `sweep` make theirs, not staged
        if args.checkpoint:
            (Path(args.out) / ".checkpoint").write_text("state")
        raise InputError("bad", key="x")

    def register(sub):
        p = sub.add_parser("fail")
        p.add_argument("-o", "--out", required=True)
        p.add_argument("--checkpoint", action="store_true")
        p.set_defaults(func=fail)

    tool = _fake_cli(monkeypatch, register)
    assert tool(["fail", "-o", str(tmp_path / "a")]) == 2
    assert not (tmp_path / "a").exists()
    assert tool(["fail", "-o", str(tmp_path / "b"), "--checkpoint"]) == 2
    assert (tmp_path / "b" / ".checkpoint").exists()  # something to resume from: kept


def test_other_os_errors_name_the_file_and_bugs_keep_their_traceback(monkeypatch, capsys):
    def unreadable(args):
        raise PermissionError(errno.EACCES, "Permission denied", "/data/stack.tif")

    def bug(args):
        raise OSError("something odd")

    def register(sub):
        sub.add_parser("read").set_defaults(func=unreadable)
        sub.add_parser("bug").set_defaults(func=bug)

    tool = _fake_cli(monkeypatch, register)
    assert tool(["read"]) == 2
    assert capsys.readouterr().err == "tool read: error: /data/stack.tif: Permission denied\n"
    with pytest.raises(OSError, match="something odd"):
        tool(["bug"])


# --------------------------------------------------------------------------- quiet, verbose


#: a command that says a lot, run in a subprocess: warnings reach stderr only outside pytest,
#: which records them in-process
CHATTY = """
import logging, sys, warnings
from labframe.errors import InputError
from labframe.logs import detail_enabled, logger_level, progress, progress_enabled, verbosity

log = logging.getLogger("thirdparty")
log.setLevel(logging.INFO)  # as trackpy sets its own logger, with a handler on stdout
log.addHandler(logging.StreamHandler(sys.stdout))


def chatty(args):
    print(f"level={verbosity()} progress={progress_enabled()} detail={detail_enabled()}")
    print("chatty: frame 1/3", file=sys.stderr)
    progress("chatty: frame 2/3")
    for _ in range(2):
        warnings.warn("few beads", UserWarning, stacklevel=1)
    warnings.warn("few beads", UserWarning, stacklevel=1)  # another line, the same message
    with logger_level("thirdparty", logging.WARNING):
        log.info("third-party chatter")
    if args.fail:
        raise InputError("bad value", key="x")
    return 0


def register(sub):
    p = sub.add_parser("chatty")
    p.add_argument("--fail", action="store_true")
    p.set_defaults(func=chatty)
"""


def _chatty(tmp_path, *argv):
    import subprocess

    (tmp_path / "chatty_cmds.py").write_text(CHATTY)
    repo = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(repo)]))
    code = "import sys; from labframe.cli import run_cli; "
    code += "sys.exit(run_cli('tool', 'd', ['chatty_cmds'], sys.argv[1:]))"
    cp = subprocess.run(
        [sys.executable, "-c", code, "chatty", *argv],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    return cp.returncode, cp.stdout.splitlines(), cp.stderr.splitlines()


def test_quiet_hides_progress_and_notes_never_warnings_or_errors(tmp_path):
    rc, out, err = _chatty(tmp_path)
    assert rc == 0
    assert err == ["chatty: frame 1/3", "chatty: frame 2/3", "tool chatty: warning: few beads"]
    assert out == ["level=0 progress=True detail=False"]  # third-party INFO silenced
    rc, out, err = _chatty(tmp_path, "-q")
    assert rc == 0
    assert out == ["level=-1 progress=False detail=False"]
    assert err == ["tool chatty: warning: few beads"]  # once, although from two lines
    # a failure under --quiet: what the command printed comes after all, then the error
    rc, out, err = _chatty(tmp_path, "--quiet", "--fail")
    assert rc == 2
    assert err == [
        "tool chatty: warning: few beads",
        "chatty: frame 1/3",
        "tool chatty: error: 'x': bad value",
    ]


def test_verbose_lets_third_party_logs_through(tmp_path):
    rc, out, err = _chatty(tmp_path, "--verbose")
    assert rc == 0
    assert out == ["level=1 progress=True detail=True", "third-party chatter"]
    rc, out, err = _chatty(tmp_path, "-q", "-v")
    assert rc == 2
    assert "not allowed with argument" in err[-1]


def test_verbosity_is_restored_after_a_command(monkeypatch, tmp_path):
    seen = []

    def register(sub):
        sub.add_parser("look").set_defaults(func=lambda a: seen.append(verbosity()) or 0)

    tool = _fake_cli(monkeypatch, register)
    assert tool(["look", "-v"]) == 0
    assert tool(["look", "--quiet"]) == 0
    assert seen == [1, -1]
    assert verbosity() == NORMAL


def test_quiet_real_command_shows_its_warning_once_and_nothing_else(tmp_path):
    import subprocess

    few = tmp_path / "few.csv"
    chain_table(bead_diameter_um=1.48, bead_sd_um=0.1, n_chains=5, seed=1).to_csv(few, index=False)
    cp = subprocess.run(
        [sys.executable, "-m", "calib", "diameter", str(few), "-o", str(tmp_path / "o"), "-q"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert cp.returncode == 0
    err = cp.stderr.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("calib diameter: warning: only 5 chains")
    assert "diameter" in cp.stdout  # the result itself still prints


# --------------------------------------------------------------------------- records list outputs


def test_staged_output_lists_the_published_files_in_the_record(tmp_path):
    with staged_output(tmp_path / "a") as stage:
        (stage / "sub").mkdir()
        (stage / "sub" / "b.csv").write_text("b")
        (stage / "a.csv").write_text("a")
        write_record(stage, "tool a")
    assert json.loads((tmp_path / "a" / "record.json").read_text())["outputs"] == [
        "a.csv",
        "sub/b.csv",
    ]
    with staged_output(tmp_path / "b") as stage:
        (stage / "a.csv").write_text("a")
        write_record(stage, "tool b", outputs=["a.csv", "elsewhere.h5"])  # the command's word
    assert json.loads((tmp_path / "b" / "record.json").read_text())["outputs"] == [
        "a.csv",
        "elsewhere.h5",
    ]
