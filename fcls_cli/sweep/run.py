"""``fcls sweep``: run a study's points on an executor, resumably; write its outputs.

Order of work: the spec and every swept value are validated, the outputs
(``STUDY/results.csv``, ``results.h5``, ``report.html``, ``spec.json``) checked, then the
points run. Each group's PI-only run goes first; its points follow, each given the
baseline's bumps so the factor and its interval are computed in the worker. Every
finished point is appended to the journal (:mod:`fcls_cli.sweep.store`) at once, so an
interrupted sweep (Ctrl-C, a lost worker, a killed process) run again with the same
spec and ``-o`` skips the finished points. A study directory holding another spec's
journal is refused unless ``--force`` (which starts over).
"""

from __future__ import annotations

import json
import sys
import time
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass
from pathlib import Path

from fcls_cli import interrupt, outputs
from fcls_cli.compensators import COMPENSATORS
from fcls_cli.errors import DataError, UsageError
from fcls_cli.schema import by_name
from fcls_cli.sweep import plants as plantmod
from fcls_cli.sweep import store
from fcls_cli.sweep.executors import make_executor
from fcls_cli.sweep.spec import generate_points
from fcls_cli.sweep.worker import build, command, run_point

OUTPUTS = ("results.csv", "results.h5", "report.html", "spec.json")
MAX_ATTEMPTS = 3  # a point whose worker is lost this often is recorded as failed
INFLIGHT_PER_WORKER = 4


@dataclass
class SweepOutcome:
    """What a sweep did."""

    study: Path
    total: int
    ran: int
    skipped: int
    failed: int
    seconds: float
    executor: str
    report: Path


class Progress:
    """Points done, rate and time left on stderr: a bar on a terminal, a line every 10 %
    (or 30 s) otherwise, nothing when quiet."""

    def __init__(self, total, already, quiet=False, stream=None, width=30):
        self.total, self.already = total, already
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self.last_line = self.t0
        self.last_tenth = already * 10 // max(total, 1)
        self.width = width
        self.finished = False

    def text(self, done):
        new = done - self.already
        dt = time.monotonic() - self.t0
        rate = new / dt * 60.0 if dt > 0 and new > 0 else None
        left = (self.total - done) / (rate / 60.0) if rate else None
        rate_s = f"{rate:,.0f} points/min" if rate else "- points/min"
        left_s = f"{left:,.0f} s left" if left is not None else "time left -"
        return f"{done:,}/{self.total:,} points, {rate_s}, {left_s}"

    def update(self, done):
        if self.quiet:
            return
        if self.tty:
            filled = int(self.width * done / max(self.total, 1))
            bar = "#" * filled + "-" * (self.width - filled)
            self.stream.write(f"\rsweep [{bar}] {self.text(done)}   ")
            self.stream.flush()
            return
        now = time.monotonic()
        tenth = done * 10 // max(self.total, 1)
        if tenth > self.last_tenth or now - self.last_line > 30.0 or done == self.total:
            self.last_tenth, self.last_line = tenth, now
            self.stream.write(f"sweep: {self.text(done)}\n")
            self.stream.flush()

    def finish(self):
        if self.tty and not self.quiet and not self.finished:
            self.stream.write("\n")
            self.stream.flush()
        self.finished = True


def prepare(spec):
    """``(points, groups, draws)`` of a spec, every swept value validated on the base run."""
    draws = None
    nominal = None
    if spec.plants:
        draws = plantmod.draw_plants(spec.plant_params, spec.plants, spec.seed, spec.plant_scale)
        nominal = plantmod.plant_model(spec.plant_params)[3]
    points, groups = generate_points(spec, draws, nominal)
    check_values(spec, points)
    return points, groups, draws


def check_values(spec, points):
    """Build each scenario's and compensator's base run, and each swept value alone on the
    first point that takes it, so a bad key or value is refused before any work. (A
    combination that is not physical, e.g. ``Fs < Fc`` from two swept keys, is that
    point's recorded error.)"""
    seen = set()
    firsts = {}
    for p in points:
        firsts.setdefault((p.scenario, p.label), p)
    for p in firsts.values():
        base_sets = [s for s in p.args["sets"] if s.split("=", 1)[0] not in spec.swept_keys()]
        build(dict(p.args, sets=base_sets))
        # and every --set as given, a swept key's too (the sweep overrides its value, but a
        # value that is no value, `--set run.duration=nan`, is refused, never ignored):
        # the point's sets without its own swept run-key values, which come last
        n_run = sum(1 for k in p.settings if not k.startswith("compensator."))
        build(dict(p.args, sets=p.args["sets"][:len(p.args["sets"]) - n_run]))
    for p in points:
        for k, v in p.settings.items():
            if (k, repr(v)) in seen:
                continue
            seen.add((k, repr(v)))
            first = firsts[(p.scenario, p.label)]
            name = p.compensator
            if k.startswith("compensator.") and k.split(".", 1)[1] not in by_name(
                    COMPENSATORS[name].params):
                continue
            others = [s for s in first.args["sets"]
                      if s.split("=", 1)[0] not in spec.swept_keys()]
            value = repr(float(v)) if isinstance(v, float) else str(v)
            try:
                build(dict(first.args, sets=[*others, f"{k}={value}"]))
            except UsageError as exc:
                raise UsageError(f"swept {k} = {value}: {exc}") from None


def plan_study(study, spec, spec_path, force):
    """Check the outputs before any work; return ``(journal, resuming)``."""
    study = Path(study)
    outputs.check_output_dir(study)
    journal = store.Journal(study / store.JOURNAL)
    stored = study / "spec.json"
    same = False
    if stored.is_file():
        try:
            same = json.loads(stored.read_text())["spec"] == json.loads(spec.to_json())
        except (OSError, ValueError, KeyError):
            same = False
    if journal.path.exists() and not same and not force:
        raise UsageError(f"{study}: holds a sweep of another spec (journal.jsonl); use another "
                         "-o, or --force to start over")
    targets = [study / n for n in OUTPUTS]
    inputs = [spec_path, spec.params, spec.plant_params]
    if study.is_dir():
        outputs.plan(targets, inputs, force or same, [study])
    return journal, same


def run_sweep(spec, study, workers=None, scheduler=None, force=False, quiet=False,
              spec_path=None, stream=None, fcls_command="fcls sweep", executor=None):
    """Run (or resume) a study; write its table, HDF5 file and report.

    ``executor``: an executor of :mod:`fcls_cli.sweep.executors` to use (and leave open)
    instead of one made from ``workers`` / ``scheduler``.

    Returns
    -------
    SweepOutcome
    """
    outputs.check_output_dir(study)  # before Path(): an empty name is not "."
    study = Path(study)
    points, groups, draws = prepare(spec)
    journal, same = plan_study(study, spec, spec_path, force)
    ex = executor or make_executor(workers, scheduler)  # a bad address: nothing written
    created = not study.exists()
    try:
        return _run_planned(spec, study, ex, executor, points, groups, draws, journal, same,
                            quiet, stream, fcls_command)
    except outputs.OutputError as exc:
        if created:
            _remove_new_study(study, journal)
        if journal.holds_points():
            raise outputs.OutputError(f"{exc}; the finished points are saved in "
                                      f"{outputs.shown(journal.path)}: run the same command "
                                      "again to resume") from None
        raise
    except Exception:
        if created:
            _remove_new_study(study, journal)
        raise


def _remove_new_study(study, journal):
    """A study directory this run created and that holds no finished point (a full disk
    at the first point, an error before any): removed, so a failed run leaves nothing."""
    if journal.holds_points():
        return
    for name in (store.JOURNAL, "spec.json", *OUTPUTS):
        p = study / name
        if p.is_file() and not p.is_symlink():
            p.unlink()
    outputs.remove_stale(study)
    try:
        study.rmdir()
    except OSError:
        pass  # it holds something else: left as it is


def _run_planned(spec, study, ex, executor, points, groups, draws, journal, same, quiet,
                 stream, fcls_command):
    from fcls_cli.sweep import report as reportmod

    try:
        study.mkdir(exist_ok=True)
        if not same:
            journal.remove()  # --force over another spec's study, or a new study
            outputs.write_files({study / "spec.json": json.dumps(
                {"spec": json.loads(spec.to_json()), "command": fcls_command,
                 "points": len(points)}, indent=1, sort_keys=True) + "\n"}, force=True,
                deferrable=False)  # in place before the first point: a resume reads it
        done = journal.read()
    except BaseException:
        if executor is None:
            ex.close(wait=False)
        raise
    done = {k: v for k, v in done.items() if k < len(points)}
    skipped = len(done)
    t0 = time.monotonic()
    progress = Progress(len(points), skipped, quiet, stream)
    describe = ex.describe()
    try:
        _drive(ex, points, groups, done, journal, progress)
    except KeyboardInterrupt:
        progress.finish()
        if not quiet:
            (stream or sys.stderr).write(
                f"sweep interrupted: {len(done)} of {len(points)} points saved in "
                f"{journal.path}; run the same command again to resume\n")
        raise
    finally:
        progress.finish()
        if executor is None:
            ex.close(wait=False)
    seconds = time.monotonic() - t0
    commands = {p.index: command(p.args, f"point-{p.index}.h5") for p in points}
    cols, rows = store.table_rows(spec, points, done, commands)
    rep = reportmod.build_study(spec, rows, draws)
    html = reportmod.render_study(rep)
    with outputs.Transaction(True) as tx:
        tx.stage_bytes(study / "results.csv", store.csv_text(cols, rows))
        store.stage_hdf5(tx, study / "results.h5", cols, rows,
                         {"spec": spec.to_json(), "robust_rule": rep["robust"]["rule"]})
        tx.stage_bytes(study / "report.html", html)
        tx.commit()
    failed = sum(1 for r in rows if r["error"])
    return SweepOutcome(study, len(points), len(points) - skipped, skipped, failed, seconds,
                        describe, study / "report.html")


def _drive(ex, points, groups, done, journal, progress):
    """Submit points as their baselines are known; journal each result as it arrives."""
    group_of = {p.index: p.group for p in points}
    baseline_of = {g: members[0] for g, members in groups.items()}
    ready = []  # point tasks whose baseline is known
    waiting_groups = []  # groups whose baseline must run first
    for g, members in groups.items():
        b = members[0]
        if b in done:
            ready += [i for i in members[1:] if i not in done]
        else:
            waiting_groups.append(g)
    waiting_groups.reverse()
    ready.reverse()
    limit = INFLIGHT_PER_WORKER * max(ex.workers, 2)
    inflight = {}
    attempts = {}

    def task(i):
        b = baseline_of[group_of[i]]
        if i == b:
            return {"index": i, "args": points[i].args, "baseline": None}
        rec = done[b]
        return {"index": i, "args": points[i].args,
                "baseline": {"median_bump": rec["row"]["median_bump"],
                             "bumps": rec["bumps"] or [], "error": rec["row"]["error"],
                             "flagged": bool(rec["row"].get("flagged")),
                             "health": rec["row"].get("health") or ""}}

    def fill():
        while len(inflight) < limit and (ready or waiting_groups):
            i = ready.pop() if ready else baseline_of[waiting_groups.pop()]
            inflight[ex.submit(run_point, task(i))] = i

    progress.update(len(done))
    fill()
    while inflight:
        finished, _ = wait(list(inflight), timeout=0.5, return_when=FIRST_COMPLETED)
        interrupt.check()
        lost = False
        for fut in finished:
            i = inflight.pop(fut)
            try:
                index, row, bumps = fut.result()
            except ex.lost_errors:
                lost = True
                attempts[i] = attempts.get(i, 0) + 1
                if attempts[i] < MAX_ATTEMPTS:
                    ready.append(i)
                    continue
                index, row, bumps = i, _lost_row(f"its worker was lost {MAX_ATTEMPTS} times"), None
            except ex.point_errors as exc:  # Dask's KilledWorker: the point's own error
                index, row, bumps = i, _lost_row(f"{type(exc).__name__}: {exc}"), None
            except Exception as exc:  # the executor failed (a lost scheduler): stop, resumable
                first = str(exc).splitlines()[0] if str(exc) else ""
                raise DataError(f"the executor failed ({type(exc).__name__}: {first}); "
                                f"{len(done)} points are saved: run the same command again "
                                "to resume") from None
            journal.append(index, row, bumps)
            done[index] = {"row": row, "bumps": bumps}
            if index == baseline_of[group_of[index]]:
                ready += [j for j in reversed(groups[group_of[index]][1:]) if j not in done]
            progress.update(len(done))
        if lost:  # the pool is broken: every point in flight runs again
            for fut, i in list(inflight.items()):
                ready.append(i)
                inflight.pop(fut)
            ex.restart()
        fill()


def _lost_row(text):
    from fcls_cli.sweep.worker import empty_row

    return empty_row(text[:400])
