"""What `undercloth fit` (and `demo`, `benchmark`) print at their end about each fitted sequence: its frames,
this run's time, each stage's time or that it was reused from an earlier run, its warnings and its folder."""

from __future__ import annotations

from pathlib import Path

from toolkit.results import ResultsLayout


def seconds(value: float) -> str:
    """A duration for people: '0.4 s', '9.5 s', '52 s', '3 min 05 s'."""
    if value < 10:
        return f"{value:.1f} s"
    if value < 600:
        return f"{value:.0f} s"
    return f"{int(value // 60)} min {value % 60:02.0f} s"


def _names(names: list[str]) -> str:
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def stage_parts(run: dict) -> tuple[list[str], list[str]]:
    """(each stage this run did, with its seconds and the frames it reused, e.g. 'refinement 11 s (5 frames
    reused)'; the stages it reused entirely from an earlier run) of a run.json."""
    done, reused = [], []
    for stage, fitted in run["fitted"].items():
        kept = run["reused"].get(stage, 0)
        if fitted == 0 and kept > 0:
            reused.append(stage)
        elif fitted == 0:
            done.append(f"no {stage}")
        else:
            done.append(f"{stage} {seconds(run['timings'][stage])}" + (f" ({kept} reused)" if kept else ""))
    return done, reused


def run_lines(run: dict, out: str | Path) -> list[str]:
    """The lines printed for one sequence's run.json, fitted into the results folder `out`."""
    done, reused = stage_parts(run)
    what = "; ".join(filter(None, [", ".join(done),
                                   f"{_names(reused)} reused from an earlier run" if reused else ""]))
    folder = ResultsLayout.of(out, run["subject"], run["sequence"]).folder
    return ([f"{run['subject']}/{run['sequence']}: {len(run['registered'])} frames in "
             f"{seconds(run['timings']['this_run'])}: {what}", f"  results: {folder}"]
            + [f"  warning: {w}" for w in run["warnings"]])


def baseline_lines(written: dict[str, int]) -> list[str]:
    """The lines printed for the baselines written ({'<subject>/<sequence>/<baseline>': frames written})."""
    return [f"baseline {key}: " + (f"{n} frames" if n else "reused from an earlier run") for key, n in written.items()]
