"""What one hostile or fuzz case did, observed rather than assumed.

A case runs one ``fcls`` command; :func:`observe` records the facts: the exit code and
its class, the lines on stderr, a traceback or an internal error in the output, every
file under the case's directory before and after (by SHA-256, symlink target or file
type), so the files created beyond the expected outputs, the pre-existing files that
changed (an input, or anything else that is not an output), the temporary files left
behind, and whether every ``.h5`` the command wrote is a log the reader accepts. The
promise (README, "Exit status") is checked on those facts and every broken part is a
named problem; a case is clean when it has none.

The tallies (:func:`tally`) are counted from the recorded cases, so an unclean case
shows in the counts (``unclean``, and the counter of each problem) as well as failing
its own test.
"""

from __future__ import annotations

import hashlib
import os
import stat
from dataclasses import asdict, dataclass, field
from pathlib import Path

from fcls_cli import outputs

EXIT_CLASS = {0: "ok", 1: "data", 2: "usage"}
PROBLEMS = ("exit_code", "stderr_lines", "traceback", "internal_error", "inputs_changed",
            "others_changed", "written_on_error", "unexpected_files", "temps_left",
            "invalid_output", "message")


def sha(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def snapshot(root):
    """``{path: fingerprint}`` of every entry under ``root``: a regular file's SHA-256,
    a symlink's target, a directory, or another file type (never opened)."""
    found = {}
    root = Path(root)
    if not root.exists():
        return found
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            try:
                st = os.lstat(p)
            except OSError:
                continue
            if stat.S_ISLNK(st.st_mode):
                found[p] = "link:" + os.readlink(p)
            elif stat.S_ISDIR(st.st_mode):
                found[p] = "dir"
            elif stat.S_ISREG(st.st_mode):
                try:
                    found[p] = sha(p)
                except OSError:
                    found[p] = "unreadable"
            else:
                found[p] = f"mode:{stat.S_IFMT(st.st_mode):o}"
    return found


def _under(path, roots):
    return any(path == r or r in path.parents for r in roots)


@dataclass
class Case:
    """The observed facts of one case (see the module docstring)."""

    kind: str
    args: list
    exit_code: int
    exit_class: str
    stderr_lines: int
    created: list = field(default_factory=list)
    changed: list = field(default_factory=list)
    inputs_changed: list = field(default_factory=list)
    temps: list = field(default_factory=list)
    problems: dict = field(default_factory=dict)
    detail: dict = field(default_factory=dict)  # what the case was (a fuzz case's damage)

    @property
    def clean(self):
        return not self.problems

    def record(self):
        d = asdict(self)
        d["clean"] = self.clean
        return d


class Observer:
    """Snapshot a case's directory before the command; :meth:`finish` observes after."""

    def __init__(self, root, inputs=(), outs=(), keep=(), extra_roots=()):
        self.root = Path(root)
        self.roots = [self.root, *map(Path, extra_roots)]
        self.inputs = [self.root / p for p in inputs]
        self.input_sha = {p: sha(p) for p in self.inputs}
        self.outs = [self.root / o for o in outs]
        # an output that is a symlink is written through: its target is the output too
        self.outs += [Path(os.path.realpath(o)) for o in self.outs if os.path.islink(o)]
        self.keep = [Path(k) for k in keep]
        self.before = {}
        for r in self.roots:
            self.before.update(snapshot(r))

    def finish(self, kind, args, exit_code, stderr, output="", codes=(0, 1, 2),
               expect=None, one_line=True):
        after = {}
        for r in self.roots:
            after.update(snapshot(r))
        problems = {}
        text = f"{output}\n{stderr}"
        if exit_code not in codes:
            problems["exit_code"] = f"exit {exit_code}, expected one of {list(codes)}"
        lines = [ln for ln in stderr.splitlines() if ln.strip()]
        if exit_code and one_line:
            if len(stderr.splitlines()) != 1 or not stderr.startswith("fcls: error: "):
                problems["stderr_lines"] = f"{len(stderr.splitlines())} lines: {stderr[:300]!r}"
            elif len(stderr) >= 700:
                problems["stderr_lines"] = f"a line of {len(stderr)} characters"
        if "Traceback" in text:
            problems["traceback"] = text[:300]
        if "internal error" in text:
            problems["internal_error"] = text[:300]
        if expect is not None and expect not in stderr:
            problems["message"] = f"{expect!r} not in {stderr[:300]!r}"
        created = sorted(p for p in after if p not in self.before)
        changed = sorted(p for p in self.before if p in after and after[p] != self.before[p]
                         and self.before[p] != "dir")
        # a stale temporary file of a dead process is removed by design (README)
        gone = sorted(p for p in self.before if p not in after
                      and not outputs.TMP_RE.match(p.name))
        temps = [p for p in after if outputs.TMP_RE.match(p.name) and not _under(p, self.keep)]
        if temps:
            problems["temps_left"] = [str(p) for p in temps]
        inputs_changed = [p for p, h in self.input_sha.items()
                          if not p.is_file() or sha(p) != h]
        if inputs_changed:
            problems["inputs_changed"] = [str(p) for p in inputs_changed]
        if exit_code:  # nothing written on error: no new name, no file changed or removed
            touched = [p for p in created + changed + gone if not _under(p, self.keep)
                       and p not in temps]
            if touched:
                problems["written_on_error"] = [str(p) for p in touched]
        else:
            unexpected = [p for p in created if not _under(p, self.outs + self.keep)
                          and p not in temps]
            if unexpected:
                problems["unexpected_files"] = [str(p) for p in unexpected]
            others = [p for p in changed + gone if not _under(p, self.outs + self.keep)
                      and p not in self.inputs]
            if others:
                problems["others_changed"] = [str(p) for p in others]
            bad = _invalid_logs([p for p in created + changed if p.suffix == ".h5"
                                 and _under(p, self.outs) and len(after.get(p, "")) == 64])
            if bad:
                problems["invalid_output"] = bad
        return Case(kind, [str(a) for a in args], exit_code,
                    EXIT_CLASS.get(exit_code, "other"), len(lines),
                    [str(p) for p in created], [str(p) for p in changed],
                    [str(p) for p in inputs_changed], [str(p) for p in temps], problems)


def _invalid_logs(paths):
    """Logs written that the reader (``fcls info``'s) refuses: ``{path: message}``."""
    from fcls_cli.errors import FclsError
    from fcls_cli.log import read_log

    bad = {}
    for p in paths:
        try:
            read_log(p)
        except FclsError as exc:
            bad[str(p)] = str(exc)
    return bad


def tally(cases):
    """Counts per kind and in total, from the recorded cases."""
    def count(group):
        t = {"cases": len(group), "clean": sum(c.clean for c in group)}
        t["unclean"] = t["cases"] - t["clean"]
        for cls in ("ok", "data", "usage", "other"):
            t[f"exit_{cls}"] = sum(c.exit_class == cls for c in group)
        t["errors"] = t["exit_data"] + t["exit_usage"] + t["exit_other"]
        for name in PROBLEMS:
            t[name] = sum(name in c.problems for c in group)
        return t

    kinds = {}
    for c in cases:
        kinds.setdefault(c.kind, []).append(c)
    return {"classes": {k: count(v) for k, v in sorted(kinds.items())}, **count(cases)}


def assert_clean(case):
    assert case.clean, f"{case.kind} {case.args}: {case.problems}"
