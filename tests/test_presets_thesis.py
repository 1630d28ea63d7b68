"""The ``fcls2001`` preset against the thesis's own numbers.

Table 3-1 ("Estimation of system parameters FCLS", thesis §3.1) and the controller
settings of the experiment files in Appendix B ("K: 0.005 tau_I: 0.01 ... anti windup:
0.05 ... tame_I: 1 ... Velocity limit: 60"), written here as the thesis prints them, not
taken from ``fcls_cli.config``. Where the thesis text is on this machine
(``../shared/reference``), Table 3-1 is also read from it.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from fcls_cli.config import ConfigBuilder

# thesis Table 3-1 (estimation, or assumption for sigma0 and sigma1); Km: spec model.md
TABLE_3_1 = {"J": 7.8911e-6, "Fc": 2.0388e-3, "Fs": 2.5600e-3, "vs": 9.5633e-3,
             "sigma0": 100.0, "sigma1": 6e-2, "sigma2": 8.9044e-5}
APPENDIX_B_PI = {"K": 0.005, "tau_I": 0.01, "anti_windup": 0.05, "tame_I": 1.0}
THESIS = Path(__file__).resolve().parents[2] / "shared" / "reference" / \
    "thesis-van-seters-2001.txt"


def test_fcls2001_plant_is_table_3_1():
    plant = ConfigBuilder("fcls2001").build()["plant"]
    for k, v in TABLE_3_1.items():
        assert plant[k] == pytest.approx(v, rel=1e-12), k
    assert plant["model"] == "lugre"
    # per-direction values unset: the thesis identified one Fc, Fs for both directions
    assert all(plant[k] is None for k in ("Fc_pos", "Fc_neg", "Fs_pos", "Fs_neg"))


def test_fcls2001_controller_is_appendix_b():
    c = ConfigBuilder("fcls2001").build()
    for k, v in APPENDIX_B_PI.items():
        assert c["controller"][k] == v, k
    assert c["safeguard"]["v_limit"] == 60.0  # "Velocity limit: 60"


def test_damping_rule_gives_table_3_1_sigma1_to_its_rounding():
    # thesis §3.1: sigma1 = 2 zeta sqrt(sigma0 J) - sigma2, zeta = 1 -> 0.0561, printed 6e-2
    t = TABLE_3_1
    s1 = 2.0 * math.sqrt(t["sigma0"] * t["J"]) - t["sigma2"]
    assert s1 == pytest.approx(0.05609, abs=1e-5)
    assert float(f"{s1:.0e}") == t["sigma1"]


@pytest.mark.skipif(not THESIS.exists(), reason="the thesis text is not on this machine")
def test_table_3_1_as_the_thesis_text_prints_it():
    text = THESIS.read_text(encoding="utf-8")
    table = text[text.index("Parameters\tEstimation\tAssumption"):
                 text.index("Table 3-1 Estimation of system parameters FCLS")]
    rows = {"J": r"^J \[", "Fc": r"^F _\{Coulomb\}", "Fs": r"^F _\{static\}",
            "vs": r"^v _\{Stribeck\}", "sigma0": r"sigma_0", "sigma1": r"^σ ₁",
            "sigma2": r"^σ_2"}
    for k, pattern in rows.items():
        line = next(ln for ln in table.splitlines() if re.search(pattern, ln))
        numbers = [float(x) for x in re.findall(r"(?<![\w.])\d+(?:\.\d+)?(?:e-?\d+)?", line)
                   if not re.fullmatch(r"[0-2]", x)]  # not the unit exponents
        assert TABLE_3_1[k] in numbers, (k, line)
