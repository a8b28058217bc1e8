"""``chainshape model fit | solve``: thin argparse layer over :mod:`chainshape.modelfit` and
:mod:`chainshape.model` (imported when a command runs, so ``--help`` stays fast)."""

from __future__ import annotations

import sys

from labframe.cli import subcommand_group


def _cmd_fit(args) -> int:
    from chainshape.modelfit import fit_command

    res = fit_command(
        args.out,
        args.contours,
        chains_path=args.chains,
        parameters=args.parameters,
        field_mT=args.field_mT,
        bead_diameter_um=args.bead_diameter_um,
        field_angle_deg=args.field_angle_deg,
        psi_sigma_deg=args.psi_sigma_deg,
        fix_Cd_from_psi=args.fix_Cd_from_psi,
        span=args.span,
        frame=args.frame,
    )
    for key in ("_psi_fit", "_contour_fit"):
        if res[key] is not None:
            print(res[key].report(), file=sys.stderr)
    if res["Cd_Pa"] is not None:
        print(
            f"C_d = {res['Cd_Pa']:.4g} Pa"
            + (f", C_b = {res['Cb_J_m']:.4g} J m" if res["Cb_J_m"] is not None else ""),
            file=sys.stderr,
        )
    for w in res["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    print(
        f"wrote {args.out}/result.json, fit_chains.csv, "
        + ("model_contours.csv, " if res["_contour_fit"] is not None else "")
        + "fit.png, record.json",
        file=sys.stderr,
    )
    return 0


def _cmd_solve(args) -> int:
    from chainshape.model import solve_command

    sol = solve_command(
        args.out,
        W_J_per_m=args.W_J_per_m,
        parameters=args.parameters,
        field_mT=args.field_mT,
        Cb_J_m=args.Cb_J_m,
        Cd_Pa=args.Cd_Pa,
        n_beads=args.n_beads,
        bead_diameter_um=args.bead_diameter_um,
        ansatz=args.ansatz,
        n_starts=args.n_starts,
        n_hops=args.n_hops,
        seed=args.seed,
        displacement=args.displacement,
    )
    print(sol.report(), file=sys.stderr)
    return 0


def register(subparsers) -> None:
    grp = subcommand_group(
        subparsers,
        "model",
        help="the minimal energy model of a chain (E_magn + E_bend + E_displ): fit C_b/W and "
        "C_d/W to measured chains, or solve for the equilibrium shape",
    )
    p = grp.add_parser(
        "fit",
        help="fit C_b/W (um^2) and C_d/W (1/um^2) to measured chains",
        description="Straight chains: their rotation angle psi vs length L gives C_d/W "
        "(cos^4 psi = C_d L^2 / 12 W, SI Fig. S9). Buckled chains: least squares between the "
        "contours and the model's equilibrium shapes gives C_b/W and C_d/W. With --parameters "
        "and --field-mT, W (J/m) is computed from the bead moment and C_b (J m), C_d (Pa) are "
        "reported. Writes result.json, fit_chains.csv, model_contours.csv, fit.png, record.json.",
    )
    p.add_argument("contours", help="contours.csv: chain, s_um, x_um, y_um, z_um (um)")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument(
        "--frame",
        type=int,
        help="frame of a time series to fit (contours.csv with a frame column)",
    )
    p.add_argument(
        "--chains",
        help="chains.csv: chain, length_um, n_beads, psi_deg (deg), "
        "shape_class (straight|rotated|buckled|broken)",
    )
    p.add_argument(
        "--parameters",
        help="parameters.json of calib (moment curve, density, bead "
        "diameter): gives W at --field-mT",
    )
    p.add_argument(
        "--field-mT", dest="field_mT", type=float, help="applied field of the experiment, mT"
    )
    p.add_argument(
        "--bead-diameter-um",
        dest="bead_diameter_um",
        type=float,
        help="bead diameter, um (default: the parameters.json value)",
    )
    p.add_argument(
        "--field-angle-deg",
        dest="field_angle_deg",
        type=float,
        help="field direction in the contours' x_um, y_um plane, degrees from +x towards +y "
        "(90 = along +y; the convention of chainshape contour --field-direction). Without it "
        "psi comes from chains.csv and the contour fit lets the model rotate freely onto "
        "the data",
    )
    p.add_argument(
        "--psi-sigma-deg",
        dest="psi_sigma_deg",
        type=float,
        help="known measurement error of psi, degrees (default: estimated)",
    )
    p.add_argument(
        "--fix-Cd-from-psi",
        dest="fix_Cd_from_psi",
        action="store_true",
        help="fix C_d/W from the psi(L) fit and fit only C_b/W to the contours",
    )
    p.add_argument(
        "--span",
        choices=("auto", "tips", "centres"),
        default="auto",
        help="contours run tip to tip (n d) or between outer bead centres "
        "((n-1) d); auto: from chains.csv length_um",
    )
    p.set_defaults(func=_cmd_fit)

    q = grp.add_parser(
        "solve",
        help="equilibrium shape of a chain for given W, C_b, C_d",
        description="Minimise E = W int ds cos^2(theta) + C_b int ds kappa^2 + C_d int dx y^2 "
        "(1+y'^2)^(3/2) for an inextensible chain of n beads with free ends, ansatz-free "
        "(discrete chain) or within an ansatz family; several starts, the lowest is reported. "
        "Writes result.json (energy_J, E_magn_J, E_bend_J, E_displ_J, psi_deg, parameters), "
        "shape.csv (s_um, x_um, y_um at the chain ends and bead contacts), record.json.",
    )
    q.add_argument("-o", "--out", required=True, help="output folder")
    q.add_argument(
        "--W-J-per-m",
        dest="W_J_per_m",
        type=float,
        help="magnetic energy per length W = 3 mu0 m^2/(4 pi d^4), J/m",
    )
    q.add_argument(
        "--parameters", help="parameters.json of calib, instead of --W-J-per-m (with --field-mT)"
    )
    q.add_argument("--field-mT", dest="field_mT", type=float, help="applied field, mT")
    q.add_argument(
        "--Cb-J-m", dest="Cb_J_m", type=float, required=True, help="bending coefficient C_b, J m"
    )
    q.add_argument(
        "--Cd-Pa",
        dest="Cd_Pa",
        type=float,
        required=True,
        help="displacement coefficient C_d, Pa (J/m^3)",
    )
    q.add_argument(
        "--n-beads", dest="n_beads", type=int, required=True, help="number of beads (>= 2)"
    )
    q.add_argument(
        "--bead-diameter-um", dest="bead_diameter_um", type=float, help="bead diameter, um"
    )
    q.add_argument(
        "--ansatz",
        default="none",
        choices=("none", "cubic", "odd5", "sine"),
        help="none: discrete chain; cubic: y = Sx + Mx^3; odd5: + Px^5; sine: A sin(kx)",
    )
    q.add_argument(
        "--n-starts", dest="n_starts", type=int, default=6, help="starting shapes (default 6)"
    )
    q.add_argument(
        "--n-hops",
        dest="n_hops",
        type=int,
        default=10,
        help="basin-hopping rounds after the starts (ansatz none; default 10)",
    )
    q.add_argument("--seed", type=int, default=0, help="seed of the random starts and hops")
    q.add_argument(
        "--displacement",
        choices=("paper", "arclength"),
        default="paper",
        help="paper: C_d int dx y^2 (1+y'^2)^(3/2); arclength: C_d int ds y^2",
    )
    q.set_defaults(func=_cmd_solve)
