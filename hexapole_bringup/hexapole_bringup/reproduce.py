"""`scripts/reproduce-paper`: every experiment of the paper's Sec. IV through the ROS graph, figures and a Markdown report.

    scripts/reproduce-paper                      # full: about 25 min of simulated time, lock-step
    scripts/reproduce-paper --quick              # fewer points, shorter dwell (the test suite runs this)
    scripts/reproduce-paper --only p_gain_sweep stepping
    scripts/reproduce-paper --from results/paper # re-analyse saved runs (their bags) without simulating
    scripts/reproduce-paper --quick --beyond-paper   # plus the section "beyond the paper" (whole-box raster through the graph and offline)

Each experiment's runs go to OUT/<experiment>/<run>/ (bag/, graph.yaml,
run.json, logs/); figures and report.md to OUT. Ctrl-C stops the running
experiment cleanly (its bag stays readable) and writes the report of what
finished.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from tqdm import tqdm

from hexapole_bringup import cube_outline, force_gain_saturation, mv_gain_sweep, p_gain_sweep, raster_scan, stepping, whole_box_graph_raster
from hexapole_bringup.experiment import Result
from hexapole_bringup.graph import ctrl_c_interrupts
from hexapole_bringup.graph_session import RunInterrupted, SessionOptions, run_plan
from hexapole_bringup.report import section_lines, write_report
from hexapole_experiments.run_data import MissingTopics, load_run
from hexapole_experiments.whole_box_raster import beyond_the_paper_markdown

class MissingRuns(FileNotFoundError):
    """--from a folder without the saved runs of an experiment."""


EXPERIMENTS = {m.NAME: m for m in (p_gain_sweep, force_gain_saturation, mv_gain_sweep, raster_scan, stepping, cube_outline)}


def run_experiment(module, out: Path, options: SessionOptions, quick: bool, simulate: bool = True) -> tuple[Result, dict]:
    """Run (or, simulate=False, only re-read) one experiment's plans, then analyse them; returns (result, timing)."""

    folder = out / module.NAME
    runs, frames, wall = [], 0, 0.0
    if not simulate:  # the runs saved in the folder, whatever mode made them
        saved = sorted(d for d in folder.iterdir() if (d / "run.json").exists()) if folder.is_dir() else []
        if not saved:
            raise MissingRuns(f"no saved runs of {module.NAME} in {folder} (run scripts/reproduce-paper --out {out} first)")
        runs = [load_run(d) for d in saved]
        return module.analyse(runs, out), {"frames": sum(r.run.get("frames", 0) for r in runs),
                                            "wall_s": sum(r.run.get("wall_s", 0.0) for r in runs), "re-analysed": True,
                                            "measurement": runs[0].run.get("measurement")}
    for plan in module.plans(quick):
        run_dir = folder / plan.name
        started = time.monotonic()
        with tqdm(total=round(plan.duration_s, 2), desc=plan.name, unit="sim s", leave=False, file=sys.stderr, disable=None, mininterval=1.0) as bar:
            def progress(now_s, bar=bar):
                bar.update(max(0.0, round(min(now_s, plan.duration_s), 2) - bar.n))

            run_plan(plan, run_dir, options, progress)
        wall += time.monotonic() - started
        frames += int(round(plan.duration_s / 0.005))
        runs.append(load_run(run_dir))
    result = module.analyse(runs, out)
    return result, {"frames": frames, "wall_s": wall}


def _print_rows(result: Result) -> None:
    for row in result.rows:
        mark = {True: "ok ", False: "NO ", None: "   "}[row.ok]
        print(f"  {mark} {row.quantity}: {row.measured}  (theory {row.theory}; {row.tolerance})", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/reproduce-paper", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/paper"), help="output folder (default results/paper)")
    parser.add_argument("--quick", action="store_true", help="fewer points and shorter dwell (about 2 min)")
    parser.add_argument("--only", nargs="+", choices=sorted([*EXPERIMENTS, whole_box_graph_raster.NAME]),
                        help=f"run these experiments only ({whole_box_graph_raster.NAME}: the graph part of --beyond-paper)")
    parser.add_argument("--from", dest="from_dir", type=Path, help="re-analyse the runs saved in this folder; no simulation")
    parser.add_argument("--time-mode", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--camera", metavar="Z_MODEL", help="measure through images and the tracker with this z model (slower)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--beyond-paper", action="store_true",
                        help="append the section 'beyond the paper': the whole-box raster with both inverse models through the "
                             "graph (quick: the 8 corners, about 2 min; full: 5 x 5 x 3 points, about 20 min), and offline with the "
                             "buoyancy offset with and without disturbance rejection (about 30 s); not counted among the paper's quantities")
    args = parser.parse_args(argv)
    ctrl_c_interrupts()  # Ctrl-C ends the run with its report of what was done (RunInterrupted below)
    out = args.from_dir or args.out
    out.mkdir(parents=True, exist_ok=True)
    options = SessionOptions(time_mode=args.time_mode, measurement="camera" if args.camera else "position",
                             z_model_file=args.camera, seed=args.seed)
    chosen = [name for name in args.only or EXPERIMENTS if name in EXPERIMENTS]
    beyond_paper = args.beyond_paper or whole_box_graph_raster.NAME in (args.only or ())
    results, timing = {}, {}
    started = time.monotonic()
    interrupted = None
    for name in chosen:
        module = EXPERIMENTS[name]
        print(f"== {module.TITLE}", flush=True)
        try:
            result, timing[name] = run_experiment(module, out, options, args.quick, simulate=args.from_dir is None)
        except (RunInterrupted, KeyboardInterrupt) as stop:
            interrupted = f"interrupted during {name}: {stop}"
            print(interrupted, file=sys.stderr)
            break
        except (MissingTopics, MissingRuns) as missing:
            print(f"{name}: {missing}", file=sys.stderr)
            return 2
        results[name] = (module.TITLE, result)
        _print_rows(result)
    total = time.monotonic() - started
    recorded = {t.get("measurement") for t in timing.values() if t.get("re-analysed")} - {None}  # --from: as the runs were made
    camera = "camera" in recorded if recorded else bool(args.camera)
    header = [f"Mode: {'quick' if args.quick else 'full'}, {args.time_mode}, measurement "
              f"{'camera images + tracker' if camera else 'position backend'}{' (as recorded)' if recorded else ''}, seed {args.seed}; "
              f"wall time {total:.0f} s.",
              "", "| experiment | simulated frames | wall (s) | frames/s |", "| --- | --- | --- | --- |"]
    header += [f"| {n}{' (re-analysed; as recorded)' if t.get('re-analysed') else ''} | {t['frames']} | {t['wall_s']:.0f} | "
               f"{t['frames'] / t['wall_s']:.0f} |" if t["wall_s"] else f"| {n} | (re-analysed) | - | - |" for n, t in timing.items()]
    if interrupted:
        header += ["", f"**{interrupted}**"]
    write_report(out / "report.md", results, header)
    beyond_failed = []
    if beyond_paper and not interrupted:
        print(f"== {whole_box_graph_raster.TITLE}", flush=True)
        try:
            beyond, timing[whole_box_graph_raster.NAME] = run_experiment(whole_box_graph_raster, out, options, args.quick,
                                                                   simulate=args.from_dir is None)
        except (RunInterrupted, KeyboardInterrupt) as stop:
            print(f"interrupted during {whole_box_graph_raster.NAME}: {stop}", file=sys.stderr)
            return 130
        with open(out / "report.md", "a") as report:
            report.write("\n" + "\n".join(section_lines(whole_box_graph_raster.TITLE, beyond)) + "\n")
            if args.beyond_paper:
                report.write(beyond_the_paper_markdown(seed=args.seed) + "\n")
        _print_rows(beyond)
        beyond_failed = [row.quantity for row in beyond.rows if row.ok is False]
    print(f"report: {out / 'report.md'}")
    failed = [r.quantity for _, res in results.values() for r in res.rows if r.ok is False] + beyond_failed
    if failed:
        print(f"{len(failed)} quantities outside their tolerance: {'; '.join(failed)}")
    return 130 if interrupted else (1 if failed else 0)


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.exit(main())
