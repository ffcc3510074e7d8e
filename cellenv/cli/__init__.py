"""The cellenv command line: run, replay, export, validate, bench, info.

  cellenv run SCENE --out DIR    run a preset and record it to DIR/run.rrd and DIR/run.mcap
  cellenv replay FILE            summarize a recording (--to-rerun OUT.rrd, --verify, --recover)
  cellenv export FILE --paraview DIR   write a recording as a ParaView series (DIR/run.pvd + .vtu)
  cellenv validate [CASE ...]    compare the solver with closed forms (exit status 1 on a miss)
  cellenv bench step             time one solver step at 642 / 2562 / 10242 / 40962 vertices beside a numpy reference
  cellenv bench tradeoff         error against closed forms versus wall time (Pareto front, presets)
  cellenv bench population       time per step per cell of 1 / 8 / 64 cells in contact
  cellenv info                   version, scene presets, Gymnasium envs and their presets
"""
from __future__ import annotations

import argparse
import json
import os
import sys


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose unknown options are reported by the subcommand they were given to
    (``cellenv run --tend 5`` prints ``cellenv run``'s usage and the nearest option, ``--t-end``), not
    by the top-level parser, whose usage would not help."""

    def parse_args(self, args=None, namespace=None):
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            target = self._subcommand_parser(ns)
            message = f"unrecognized arguments: {' '.join(extras)}"
            hints = []
            import difflib
            options = [o for a in target._actions for o in a.option_strings if o.startswith("--")]
            for word in extras:
                if word.startswith("-"):
                    near = difflib.get_close_matches(word.split("=")[0], options, n=1, cutoff=0.6)
                    if near:
                        hints.append(f"{word.split('=')[0]} → did you mean {near[0]}?")
            target.error(message + ("; " + "; ".join(hints) if hints else "")
                         + f" (see `{target.prog} --help`)")
        return ns

    def _subcommand_parser(self, ns) -> argparse.ArgumentParser:
        """The deepest subcommand parser the namespace reached (``cellenv bench step``)."""
        parser = self
        while True:
            subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
            if not subs:
                return parser
            chosen = getattr(ns, subs[0].dest, None)
            if chosen is None or chosen not in subs[0].choices:
                return parser
            parser = subs[0].choices[chosen]


def _positive_steps(text: str) -> int:
    """``--steps``: an integer >= 1 (a run of zero steps would record nothing and call itself finished)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: allowed is an integer >= 1") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} is invalid: allowed is an integer >= 1 (leave --steps out to run "
                                         f"the preset's own duration)")
    return n


def _limit_threads():
    # Thread oversubscription on small machines made sparse solves up to 50x slower.
    for var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
        os.environ.setdefault(var, "1")


_HEAD = ("case", "level", "N", "quantity", "simulated", "closed form", "error", "order", "tol", "ok")
_WIDTHS = (17, 5, 6, 30, 12, 16, 16, 5, 5, 4)          # streamed rows: fixed columns


def _row_cells(rows):
    lines = []
    for r in rows:
        if r["error_kind"] == "bound":          # an inequality: show the bound, and the violation if any
            expected, error, tol = f"{r['bound']} {r['expected']:.6g}", "" if r["passed"] else f"{r['rel_error']:.2e}", ""
        else:
            kind = "" if r["error_kind"] == "relative" else " (abs)"
            expected, error = f"{r['expected']:.6g}", f"{r['rel_error']:.2e}{kind}"
            tol = "" if r["tolerance"] is None else f"{r['tolerance']:.0e}"
        lines.append((r["case"], str(r["level"]), str(r["n_vertices"]), r["quantity"], f"{r['simulated']:.6g}",
                      expected, error, "" if r.get("order") is None else f"{r['order']:.2f}", tol,
                      "ok" if r["passed"] else "FAIL"))
    return lines


def _print_table(rows, out=None, header=True, widths=None):
    out = sys.stdout if out is None else out
    lines = _row_cells(rows)
    if widths is None:
        widths = [max(len(h), *(len(l[i]) for l in lines)) if lines else len(h) for i, h in enumerate(_HEAD)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    if header:
        print(fmt.format(*_HEAD).rstrip(), file=out)
        print("  ".join("-" * w for w in widths), file=out)
    for l in lines:
        print(fmt.format(*l).rstrip(), file=out)
    for r in rows:
        if r.get("note"):
            print(f"note: {r['case']} level {r['level']} {r['quantity']}: {r['note']}", file=out)
    out.flush()


def cmd_validate(args) -> int:
    from cellenv import extremes_rows  # noqa: F401  (adds the env and recording rows to the extremes case)
    from solver.validation.registry import CASES, SLOW_CASES, run_cases
    names = args.cases or [c for c in CASES]
    levels = args.levels or ([args.level] if args.level is not None else None)
    if args.plots:
        try:
            from cellenv.cli.run import _make_dir, check_out_dir
            _make_dir(check_out_dir(args.plots, overwrite=True))
        except ValueError as e:
            print(f"cellenv validate: {str(e).replace('--out', '--plots')}", file=sys.stderr)
            return 2
    unknown = [n for n in names if n not in CASES and n not in SLOW_CASES]
    if unknown:                                 # before the first case runs
        print(f"cellenv validate: unknown validation case(s) {unknown}: allowed are "
              f"{', '.join([*CASES, *SLOW_CASES])}", file=sys.stderr)
        return 2
    results = []
    try:
        for i, name in enumerate(names):        # each case's rows as soon as it finishes
            res = run_cases([name], levels, args.set or [])[0]
            results.append(res)
            if args.json:
                for r in res.rows:
                    r = dict(r)
                    r.pop("order_range", None)
                    print(json.dumps(r), flush=True)
            else:
                _print_table(res.rows, header=(i == 0), widths=_WIDTHS)
    except ValueError as e:
        print(f"cellenv validate: {e}", file=sys.stderr)
        return 2
    if args.plots:
        from cellenv.cli.validation_plots import write_plots
        paths = write_plots(results, args.plots)
        if not args.json:
            for p in paths:
                print(f"wrote {p}")
    failed = [res.case for res in results if not res.passed]
    if failed:
        print(f"FAILED: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def cmd_run(args) -> int:
    import signal

    from cellenv.cli.run import run_scene
    from cellenv.numba_cache import announce_if_cold
    announce_if_cold()                       # one line on stderr if a kernel the run needs must compile
    try:
        summary = run_scene(args.scene, args.out, steps=args.steps, t_end=args.t_end,
                            overrides=args.set or [], every=args.every, progress=not args.quiet,
                            resume=args.resume, overwrite=args.overwrite,
                            checkpoint_every=args.checkpoint_every, paraview=args.paraview)
    except ValueError as e:
        print(f"cellenv run: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        from cellenv.files import os_error_text
        print(f"cellenv run: {os_error_text(e, args.out)}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    failure = summary.get("failure") or {}
    if failure.get("reason") == "io_error":
        print(f"cellenv run: cannot write the run: {failure['message']}; {summary['out']}/scene.json marks it "
              f"failed (the last checkpoint and the frames before the error are kept)", file=sys.stderr)
        return 1
    if summary["status"] == "interrupted":
        print(f"cellenv run: interrupted by {summary['signal']}; resume with cellenv run --resume "
              f"{os.path.join(summary['out'], 'checkpoint.npz')} --out NEW_DIR", file=sys.stderr)
        return 128 + int(getattr(signal, summary["signal"]))
    if summary["status"] == "failed" and summary["out"].endswith("-run"):
        print(f"cellenv run: the run failed; the previous run in {os.path.dirname(summary['out'])} is kept, "
              f"the failed one is in {summary['out']}", file=sys.stderr)
    return 0 if summary.get("failure") is None else 1


def cmd_replay(args) -> int:
    from cellenv.cli.replay import main as replay_main
    return replay_main(args)


def cmd_export(args) -> int:
    from cellenv.export import export_paraview
    from cellenv.recording import RecordingFormatError
    try:
        pvd = export_paraview(args.file, args.paraview, every=args.every)
    except (ValueError, FileNotFoundError, RecordingFormatError) as e:
        print(f"cellenv export: {e}", file=sys.stderr)
        return 2
    except OSError as e:                      # /proc, /sys, a path under a file, a full disk
        from cellenv.files import os_error_text
        print(f"cellenv export: {os_error_text(e, args.paraview)}", file=sys.stderr)
        return 2
    print(f"wrote {pvd}")
    return 0


def cmd_bench(args) -> int:
    stream = sys.stderr if args.json else sys.stdout
    try:
        if args.bench == "step":
            from cellenv.bench.step import bench_step, step_table
            result = bench_step(levels=args.levels, repeats=args.repeats, scenes=args.variants,
                                steppers=args.steppers, stream=stream, budget_s=args.budget, plots=args.plots,
                                large_budget_s=args.large_budget)
            if not args.json:
                print(step_table(result))
        elif args.bench == "population":
            from cellenv.bench.population import bench_population, population_table
            result = bench_population(cells=args.cells, level=args.level, rounds=args.rounds, steps=args.steps,
                                      radius=args.radius, t_end=args.t_end, stream=stream)
            if not args.json:
                print(population_table(result))
        else:
            from cellenv.bench.tradeoff import bench_tradeoff, print_report
            result = bench_tradeoff(quick=args.quick, seeds=args.seeds, levels=args.levels, cases=args.cases,
                                    steppers=args.steppers, max_point_s=args.max_point_s, plots=args.plots,
                                    stream=stream)
            if not args.json:
                print_report(result)
    except ValueError as e:
        print(f"cellenv bench {args.bench}: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=2))
    return 0


def cmd_info(args) -> int:
    import solver
    from solver.scene import PRESETS
    print(f"cellenv {solver.__version__}")
    print("scene presets (cellenv run SCENE, solver.preset(NAME)):")
    width = max(len(n) for n in PRESETS)
    for name, sc in PRESETS.items():
        print(f"  {name:{width}s} terms: {', '.join(sc.terms)}")
        print(f"  {'':{width}s} {sc.description}")
    from solver.population_presets import POPULATION_PRESETS
    print("population presets (cellenv run NAME, solver.population_preset(NAME).build()):")
    for name, pp in POPULATION_PRESETS.items():
        print(f"  {name:{width}s} {len(pp.centers)} cells, {pp.duration:g} τ")
        print(f"  {'':{width}s} {pp.description}")
    import gymnasium
    from cellenv.envs import ENV_PRESETS
    ids = sorted(k for k, s in gymnasium.registry.items() if str(s.entry_point).startswith("cellenv."))
    print("Gymnasium envs (import cellenv; gymnasium.make(ID, preset=NAME)):")
    for env_id in ids:
        spec = gymnasium.registry[env_id]
        goal = "" if spec.reward_threshold is None else f", reward_threshold {spec.reward_threshold:g}"
        print(f"  {env_id:34s} at most {spec.max_episode_steps} actions per episode{goal}")
    print("env presets (every env; an env may adjust the step size or substeps, see its docstring):")
    for name, p in ENV_PRESETS.items():
        sc = solver.preset("migration", **p["scene"])
        n = 10 * 4 ** sc.level + 2
        visc = f"eta_s = {sc.eta_s:g}, zeta_s = {sc.zeta_s:g}" if sc.eta_s or sc.zeta_s else "no viscosity"
        if sc.stepper == "semi-implicit":
            stepping = f"semi-implicit, {p.get('semi_steps_per_action', 1)} step(s) per action"
        else:
            stepping = (f"explicit, equal substeps of at most {p['dt_safety']:g} x the stability estimate"
                        + (f" (at least {p['min_substeps']})" if p.get("min_substeps", 1) > 1 else ""))
        print(f"  preset {name:9s} {n} vertices, {visc}, {stepping}, exactly {p['action_period']:g} τ per action")
    return 0


def _version() -> str:
    import solver
    return f"cellenv {solver.__version__}"


def _case_help() -> str:
    from solver.validation import registry
    fast = ", ".join(registry.CASES)
    slow = ", ".join(registry.SLOW_CASES)
    return (f"cases to run (default: every fast one): {fast}; slow, run only when named: {slow} "
            f"(remesh-gaps ~1.5 min, migration-long ~40 s, extremes ~10 s)")


def _preset_help() -> str:
    from solver.population_presets import POPULATION_PRESETS
    from solver.scene import PRESETS
    return ("preset name (default: migration): " + ", ".join(PRESETS) + "; populations of cells in contact: "
            + ", ".join(POPULATION_PRESETS))


def _steps_help() -> str:
    from solver.scene import PRESETS
    from solver.population_presets import POPULATION_PRESETS
    durations = ", ".join(f"{name} {sc.duration:g} τ" for name, sc in (*PRESETS.items(), *POPULATION_PRESETS.items()))
    return (f"number of steps, an integer >= 1 (default: the preset's own simulated time: {durations}; "
            f"a resumed run goes on to that time)")


def _bench_without_benchmark(parser):
    def run(args) -> int:
        parser.print_usage(sys.stderr)
        print(f"{parser.prog}: choose a benchmark: `cellenv bench step` (ms per solver step beside a numpy "
              f"reference), `cellenv bench tradeoff` (error against wall time) or `cellenv bench population` (ms per "
              f"step per cell of k cells in contact); `cellenv bench step --help` "
              f"lists its options", file=sys.stderr)
        return 2
    return run


def _format_warning(message, category, filename, lineno, line=None):
    # the command line has no user code to point at: the warning alone, not a line inside cellenv
    return f"cellenv: {category.__name__}: {message}\n"


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="cellenv", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=_version())
    sub = p.add_subparsers(dest="command", required=True)

    v = sub.add_parser("validate", help="compare the solver with closed-form solutions")
    v.add_argument("cases", nargs="*", help=_case_help())
    v.add_argument("--level", type=int, help="run one mesh level (icosphere subdivision; lattice refinement for poiseuille)")
    v.add_argument("--levels", type=int, nargs="+", help="run several levels (observed order between them)")
    v.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a scene parameter")
    v.add_argument("--json", action="store_true", help="one JSON object per row")
    v.add_argument("--plots", metavar="DIR", help="write PNG plots to DIR")
    v.set_defaults(func=cmd_validate)

    r = sub.add_parser("run", help="run a preset scene and record it (DIR/run.rrd, DIR/run.mcap)")
    r.add_argument("scene", nargs="?", default="migration", help=_preset_help())
    r.add_argument("--out", required=True, metavar="DIR", help="output directory (new, or --overwrite)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the run already in DIR (only once the new run finished: a failed or "
                        "interrupted one is kept in DIR/failed-run or DIR/interrupted-run)")
    r.add_argument("--checkpoint-every", type=int, default=20, metavar="K",
                   help="write DIR/checkpoint.npz every K recorded frames (default 20; 0: only at the end); "
                        "also on SIGINT/SIGTERM")
    r.add_argument("--steps", type=_positive_steps, help=_steps_help())
    r.add_argument("--t-end", type=float, help="simulated time to reach (not with --steps)")
    r.add_argument("--every", type=int, default=10, help="record every N steps (default 10)")
    r.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a scene parameter")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--resume", metavar="CHECKPOINT", help="continue a run from its DIR/checkpoint.npz "
                   "(bitwise identical to not stopping); the scene comes from the checkpoint")
    r.add_argument("--paraview", action="store_true", help="also write DIR/paraview/run.pvd (+ one .vtu per "
                   "recorded frame: tension, velocity, regulator) for ParaView")
    r.set_defaults(func=cmd_run)

    ex = sub.add_parser("export", help="write a recording as a ParaView series (.pvd + .vtu)")
    ex.add_argument("file", help="a recording written by cellenv (.mcap: with velocities; .rrd: float32, none)")
    ex.add_argument("--paraview", required=True, metavar="DIR", help="output folder: DIR/run.pvd, DIR/run_*.vtu")
    ex.add_argument("--every", type=int, default=1, help="export every N-th frame (and the last; default 1)")
    ex.set_defaults(func=cmd_export)

    rp = sub.add_parser("replay", help="summarize, convert or re-simulate a recording (.mcap or .rrd)")
    rp.add_argument("file", help="a recording written by cellenv (.mcap or .rrd)")
    rp.add_argument("--to-rerun", metavar="OUT.rrd", help="convert an MCAP recording to a rerun file")
    rp.add_argument("--overwrite", action="store_true", help="let --to-rerun replace an existing OUT.rrd")
    rp.add_argument("--verify", action="store_true",
                    help="re-simulate from the stored scene and actions; exit 1 if the largest deviation "
                         "exceeds --tolerance")
    rp.add_argument("--tolerance", type=float, default=1e-12, help="for --verify (default 1e-12)")
    rp.add_argument("--recover", action="store_true",
                    help="read a torn file (from a killed writer): the frames before the tear")
    rp.add_argument("--json", action="store_true", help="print the result as JSON")
    rp.set_defaults(func=cmd_replay)

    b = sub.add_parser("bench", help="benchmarks: step (ms per solver step), tradeoff (error against wall time), "
                                    "population (ms per step per cell of k cells)")
    b.set_defaults(func=_bench_without_benchmark(b))
    bsub = b.add_subparsers(dest="bench", metavar="{step,tradeoff,population}")
    bs = bsub.add_parser("step", help="ms per step at 642 / 2562 / 10242 / 40962 vertices beside a numpy/scipy "
                                      "reference step of the same physics")
    bs.add_argument("--levels", type=int, nargs="+", default=[3, 4, 5, 6],
                    help="icosphere levels (default 3 4 5 6: 642 to 40962 vertices)")
    bs.add_argument("--repeats", type=int, default=200, help="interleaved step pairs per row (default 200)")
    bs.add_argument("--variants", "--scenes", nargs="+", default=["friction", "viscous", "viscous-ssor", "viscous-natural", "shear"],
                    help="friction (migration preset: polarized tension + bending + osmotic, diagonal solve), "
                         "viscous (the same + eta_s = zeta_s = 1; icosphere multigrid from 20000 vertices), viscous-ssor "
                         "(viscous with the single-level block SSOR solver, side by side), viscous-natural (viscous "
                         "with SSOR and without the reverse Cuthill-McKee vertex order), shear (shear preset), "
                         "friction-jacobi (friction, the semi-implicit CG with Jacobi instead of the lagged factor), "
                         "regulator (self-polarization preset timed against the friction scene: the regulator's overhead)")
    bs.add_argument("--steppers", nargs="+", help="explicit and/or semi-implicit (default: every stepper)")
    bs.add_argument("--budget", type=float, default=6.0,
                    help="stop a row once the reference has used this many seconds (at least 10 pairs; default 6)")
    bs.add_argument("--large-budget", type=float, default=3.0,
                    help="the same for 40962-vertex rows (at least 3 pairs; default 3)")
    bs.add_argument("--plots", metavar="DIR", help="write DIR/bench_step.png")
    bs.add_argument("--json", action="store_true", help="print the result as JSON (progress to stderr)")
    bs.set_defaults(func=cmd_bench)
    bt = bsub.add_parser("tradeoff", help="error against closed forms vs wall time per simulated τ: "
                                          "Pareto front and recommended presets")
    bt.add_argument("--quick", action="store_true", help="levels 2-3 and a short grid (< 1 min)")
    bt.add_argument("--seeds", type=int, default=3, help="random mesh rotations + jitter per point (default 3)")
    bt.add_argument("--levels", type=int, nargs="+", help="icosphere levels (default 2 3 4 5; quick: 2 3)")
    bt.add_argument("--cases", nargs="+", default=["migration", "relaxation"], help="migration and/or relaxation")
    bt.add_argument("--steppers", nargs="+", help="explicit and/or semi-implicit (default: every stepper)")
    bt.add_argument("--max-point-s", type=float,
                    help="skip points predicted to take longer per seed (default 20; quick: 2)")
    bt.add_argument("--plots", metavar="DIR", help="write DIR/bench_tradeoff.png")
    bt.add_argument("--json", action="store_true", help="print the result as JSON (progress to stderr)")
    bt.set_defaults(func=cmd_bench)
    bp = bsub.add_parser("population", help="ms per shared step per cell of k cells in contact (solver.Population)")
    bp.add_argument("--cells", type=int, nargs="+", default=[1, 8, 64], help="population sizes k (default 1 8 64)")
    bp.add_argument("--level", type=int, default=3, help="icosphere level of every cell (default 3: 642 vertices)")
    bp.add_argument("--rounds", type=int, default=4, help="interleaved timing rounds (default 4)")
    bp.add_argument("--steps", type=int, default=40, help="steps per round (k >= 64: a fifth, at least 2; default 40)")
    bp.add_argument("--radius", type=float, default=1.0, help="cell radius R [l] (default 1)")
    bp.add_argument("--t-end", type=float, help="run each population for this simulated time once, timed whole [τ]")
    bp.add_argument("--json", action="store_true", help="print the result as JSON (progress to stderr)")
    bp.set_defaults(func=cmd_bench)

    i = sub.add_parser("info", help="version, scene presets, Gymnasium envs and their presets")
    i.set_defaults(func=cmd_info)
    return p


def main(argv=None) -> int:
    import warnings
    _limit_threads()
    args = build_parser().parse_args(argv)
    formatter = warnings.formatwarning
    warnings.formatwarning = _format_warning
    try:
        return args.func(args)
    finally:
        warnings.formatwarning = formatter


if __name__ == "__main__":
    sys.exit(main())
