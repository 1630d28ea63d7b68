"""The README's thesis tables against the CSV that `make thesis` writes (slow: ~40 s).

Each factor the README quotes, its 95 % interval and its true-velocity factor must be
the generated CSV's to the digits printed; a flagged or stopped run must be called so.
"""

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SIMULATION = {
    "none": ["none"],
    "coulomb, relay, no adjustments": ["coulomb"],
    "coulomb, margin 4, tanh 1000": ["coulomb-lim1000"],
    "coulomb, margin 4, tanh 10": ["coulomb-lim10"],
    "lugre1, exact internal model": ["lugre1"],
    "lugre4 (spreeuwers1999), 1 kHz / 20 kHz / from 0 / robust":
        ["lugre4", "lugre4-20kHz", "lugre4-zero", "lugre4_robust"],
}
RIG = {
    "lfffc standard (150 training periods; early stopping keeps period 102's weights)":
        ["lfffc"],
    "lfffc two-distribution": ["lfffc2"],
    "coulomb, all adjustments (tanh 4, margin 4, two directions)": ["coulomb-all"],
    "lugre1, exact / naive forward Euler": ["lugre1", "lugre1-naive"],
    "lugre4 published / robust": ["lugre4", "lugre4_robust"],
    "fixed (true Stribeck, no adaptation)": ["fixed"],
}
NUMBER = r"-?\d+(?:\.\d+)?"


def table_rows(text, keys):
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] in keys:
            rows[cells[0]] = cells[1:]
    assert set(rows) == set(keys), set(keys) - set(rows)
    return rows


def close(text, value):
    digits = len(re.sub(r"[^0-9]", "", text.lstrip("0.").split("e")[0])) or 1
    return float(text) == pytest.approx(value, rel=10 ** (1 - digits))


def check_part(part, row, true_part=None):
    if row["stopped"]:
        assert "stopped" in part, (part, row)
        return
    if row["flagged"]:
        assert "flagged" in part, (part, row)
        return
    assert "flagged" not in part, (part, row)
    first = re.search(NUMBER, part).group(0)
    assert close(first, float(row["factor"])), (part, row["factor"])
    ci = re.search(rf"\[({NUMBER}), ({NUMBER})\]", part)
    if ci:
        assert close(ci.group(1), float(row["factor_ci_lo"])), (part, row["factor_ci_lo"])
        assert close(ci.group(2), float(row["factor_ci_hi"])), (part, row["factor_ci_hi"])
    if true_part and true_part != "—":
        assert close(re.search(NUMBER, true_part).group(0), float(row["factor_true"])), (
            true_part, row["factor_true"])


@pytest.mark.slow
def test_readme_thesis_tables_match_the_generated_csv(tmp_path):
    fcls = f"env PYTHONPATH={ROOT} {sys.executable} -m fcls_cli"
    subprocess.run(["make", "-s", "thesis", f"OUT={tmp_path}", f"FCLS={fcls}", "STAMP="],
                   cwd=ROOT, check=True, capture_output=True, env=os.environ.copy())
    readme = (ROOT / "README.md").read_text()
    for name, keys, true_col in (("simulation", SIMULATION, False), ("rig", RIG, True)):
        rows = list(csv.DictReader((tmp_path / "thesis" / f"{name}.csv").open()))
        if name == "simulation":  # two scenarios: lugre4 runs in the second
            by = {(r["label"], r["scenario"]): r for r in rows}
            pick = {lbl: by.get((lbl, "2")) or by[(lbl, "1")] for lbl, _ in by}
        else:
            pick = {r["label"]: r for r in rows}
        for key, cells in table_rows(readme, keys).items():
            labels = keys[key]
            parts = cells[0].split(" / ") if len(labels) > 1 else [cells[0]]
            trues = (cells[1].split(" / ") if len(labels) > 1 else [cells[1]]) if true_col \
                else [None] * len(labels)
            assert len(parts) == len(labels), (key, parts)
            for label, part, true_part in zip(labels, parts, trues, strict=True):
                if label == "none":
                    none = pick["none"] if name == "rig" else next(
                        r for r in rows if r["label"] == "none" and r["scenario"] == "1")
                    m = re.fullmatch(rf"1 \(({NUMBER}) rad/s, stuck ({NUMBER}) s\)", part)
                    assert m and close(m.group(1), float(none["median_bump"])), part
                    assert close(m.group(2), float(none["stuck_time"])), part
                    continue
                check_part(part, pick[label], true_part)
