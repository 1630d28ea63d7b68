"""Planted faults: one-line source patches that a fast test must catch (issue #15, item 7).

Each fault copies the package to a temporary directory, applies one textual patch
(the ``old`` text must occur exactly once), and runs one fast test file (optionally a
``-k`` selection) in a subprocess against the copy, with its own numba cache. The
fault is *caught* when pytest exits 1 (tests ran and failed); an exit 2-5 (collection
or import error, no tests) is not counted as caught.

``CORE`` lists the faults in the compiled core (plant, friction, compensator kernels);
``tests/test_planted_faults.py`` (slow suite) runs ``SLOW``, a share of them. Every fault
here (51: ``CORE`` and ``PURE``) was run when ``tests/test_references.py`` was written, and
every one was caught; run them all again with::

    PYTHONPATH=. python -m tests.planted_faults [-j 2] [ID ...]
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REF = "tests/test_references.py"


@dataclass(frozen=True)
class Fault:
    id: str
    path: str  # relative to the repository root
    old: str
    new: str
    test: str = REF
    select: str = ""  # pytest -k expression (empty: the whole file)


FR, PL = "fcls_cli/model/friction.py", "fcls_cli/model/plant.py"
AD, CO = "fcls_cli/compensators/adaptive.py", "fcls_cli/compensators/common.py"
LE, MO = "fcls_cli/compensators/learning.py", "fcls_cli/compensators/model.py"
ST, IM, ME = "fcls_cli/identify/steps.py", "fcls_cli/importers.py", "fcls_cli/metrics.py"
PLANT_K = "steady or plant or stiction or stribeck"
COMP_K = "law or fixed or lfffc or bspline or robust"

CORE = (
    Fault("F1", FR, "        return stribeck_g(absv, fc, fs, vs)\n    return fc",
          "        return stribeck_g(absv, fc, fs, vs)\n    return 1.2 * fc", select=PLANT_K),
    Fault("F2", FR, "np.exp(-r * r)", "np.exp(-r)", select=PLANT_K),
    Fault("F3", FR, "        return fs\n    return fc", "        return fc\n    return fc",
          select=PLANT_K),
    Fault("F4", FR, "return p[P_FC_N] * scale,", "return p[P_FC_P] * scale,", select=PLANT_K),
    Fault("F5", FR, "0.0 if model == MODEL_COULOMB else s2 * vi",
          "0.0 if model == -1 else s2 * vi", select=PLANT_K),
    Fault("F6", PL, "    c = s2 / J\n", "    c = 2.0 * s2 / J\n", select=PLANT_K),
    Fault("F7", PL, "return p[P_S0] * st[2] + p[P_S1] * zdot + s2 * v",
          "return p[P_S0] * st[2] + p[P_S1] * zdot + 2.0 * s2 * v", select="logged"),
    Fault("F9", PL, "        return min(max(T, -lim), lim)",
          "        return min(max(T, -lim), 0.9 * lim)", select="logged"),
    Fault("F10", PL, "    if model == MODEL_COULOMB:\n        s2 = 0.0\n    level",
          "    if model == -1:\n        s2 = 0.0\n    level", select="logged"),
    Fault("F8", PL, "    a11 = -(s1 + s2) / J", "    a11 = -(s1 + 2.0 * s2) / J",
          select=PLANT_K),
    Fault("D1", PL, "else min(t / tau, 1.0)", "else min(t / tau, 2.0)", select="drift"),
    Fault("D2", PL, "(1.0 - math.exp(-t / p[P_DRIFT_TAU]))",
          "(1.0 - math.exp(-2.0 * t / p[P_DRIFT_TAU]))", select="drift"),
    Fault("L1", PL, "lp[L_SPRING_RATE] * t)", "lp[L_SPRING_RATE] * 0.5 * t)", select="drift"),
    Fault("L2", PL, "2.0 * math.pi * lp[L_RIPPLE_FREQ] * x + lp[L_RIPPLE_PHASE]",
          "math.pi * lp[L_RIPPLE_FREQ] * x + lp[L_RIPPLE_PHASE]", select="drift"),
    Fault("C1", MO, "+ s2 * v) / p[friction.P_KM]", "+ 2.0 * s2 * v) / p[friction.P_KM]",
          select=COMP_K),
    Fault("C2", CO, "math.tanh(gain * x)", "math.tanh(2.0 * gain * x)", select=COMP_K),
    Fault("C3", CO, "av ** (mu - 1.0)", "av ** (mu - 0.5)", select=COMP_K),
    Fault("C4", AD, "if margin > 0.0 and abs(inp[IN_VREF]) >= margin:",
          "if margin > 0.0 and abs(inp[IN_VREF]) < margin:", select=COMP_K),
    Fault("C5", AD, "a_use = s[CS_ANEG] if (two and vsrc < 0.0) else s[CS_APOS]",
          "a_use = s[CS_APOS]", select=COMP_K),
    Fault("C6", AD, "s[old] += k * abs(vp) ** mu", "s[old] += 0.0", select=COMP_K),
    Fault("C7", AD, "math.exp(-s0 * abs(v) * dt / g)", "math.exp(-s0 * abs(v) * dt / (2.0 * g))",
          select=COMP_K),
    Fault("C8", AD, "F = s0 * z + s1 * zdot + s2 * v", "F = s0 * z + s1 * zdot", select=COMP_K),
    Fault("C9", AD, "phi0 = inp[IN_AREF] - lam * dxe", "phi0 = inp[IN_AREF] + lam * dxe",
          select=COMP_K),
    Fault("C10", AD, "th = s[i] - dt * p[G_GAMMA + i]", "th = s[i] + dt * p[G_GAMMA + i]",
          select=COMP_K),
    Fault("C11", AD, "th -= dt * p[G_LEAK] *", "th -= 2.0 * dt * p[G_LEAK] *", select=COMP_K),
    Fault("C12", AD, 'pl["sigma1"] * pl["Fs"] / fc]', 'pl["sigma1"] * fc / pl["Fs"]]',
          select=COMP_K),
    Fault("C13", AD, "boundary = 2.0 * self.dt", "boundary = 1.0 * self.dt", select=COMP_K),
    Fault("C14", LE, "u = (1.0 - f) * w[i] + f * w[i + 1]", "u = f * w[i] + (1.0 - f) * w[i + 1]",
          select=COMP_K),
    Fault("C15", LE, "w[j] += gamma * num[j] / den[j]", "w[j] += gamma * num[j]",
          select=COMP_K),
    Fault("C16", LE, "d1 = gamma * f * ufb", "d1 = gamma * (1.0 - f) * ufb", select=COMP_K),
    Fault("C17", LE, "np.linspace(mid, hi, n_side + 1)[1:]", "np.linspace(mid, hi, n_side)[1:]",
          select="centres or lfffc2"),
    Fault("C18", AD, "    if margin > 0.0 and abs(inp[IN_VREF]) >= margin:\n        return u",
          "    if margin > 0.0 and abs(inp[IN_VREF]) >= 2.0 * margin:\n        return u",
          select=COMP_K),
    Fault("C19", AD, "sd = min(max(d / p[G_BL], -1.0), 1.0)",
          "sd = min(max(d / p[G_BL], -2.0), 2.0)", select=COMP_K),
)

PURE = (
    Fault("K1", ST, "var=jerk_psd * dt)", "var=jerk_psd)", select="kalman"),
    Fault("K2", ST, "[[1.0, dt, 0.5 * dt * dt]", "[[1.0, dt, dt * dt]", select="kalman"),
    Fault("K3", ST, "C = Ps[k] @ F.T @ np.linalg.inv(Pp)", "C = Ps[k] @ F @ np.linalg.inv(Pp)",
          select="kalman"),
    Fault("K4", ST, "    P0 = np.diag([max(x_var, 1e-12), max(v_var, 1e-6), 1e4])",
          "    P0 = np.diag([max(x_var, 1e-12), max(v_var, 1e-6), 1e2])", select="kalman"),
    Fault("I1", IM, "values = gain * (np.asarray(raw[sig], np.float64) - offset)",
          "values = gain * np.asarray(raw[sig], np.float64) - offset", select="calibration"),
    Fault("M1", ME, "v[i] / (v[i] - v[j])  # linear", "v[j] / (v[i] - v[j])  # linear",
          select="reversal or stuck or warmup"),
    Fault("M2", ME, "bump_signed=float(es[k])", "bump_signed=float(-es[k])",
          select="reversal or stuck or warmup"),
    Fault("M3", ME, "i0 = int(np.ceil((tr - options.pre - t0)",
          "i0 = int(np.ceil((tr - 2 * options.pre - t0)", select="reversal or stuck or warmup"),
    Fault("M4", ME, "(np.abs(v_m[i0:i1]) < thr) & (np.abs(v_ref[i0:i1]) > thr)",
          "(np.abs(v_m[i0:i1]) < thr)", select="reversal or stuck or warmup"),
    Fault("M5", ME, "max(0.0, -es.min())", "max(0.0, es.max())",
          select="reversal or stuck or warmup"),
    Fault("M6", ME, "return baseline_bump / bump", "return bump / baseline_bump",
          select="reversal or stuck or warmup"),
    Fault("M7", ME, "r.warmup = bool(r.t < t_warm)", "r.warmup = bool(r.t < 0.5 * t_warm)",
          select="reversal or stuck or warmup"),
    Fault("M8", ME, "rms_error=float(np.sqrt(np.mean(e * e)))",
          "rms_error=float(np.mean(np.abs(e)))", select="bootstrap"),
    Fault("M9", ME, "high = np.abs(v_ref) > 0.5 * vmax", "high = np.abs(v_ref) > 0.4 * vmax",
          select="bootstrap"),
    Fault("M10", ME, "summarise([r for r in evaluated if r.direction == d], options)",
          "summarise(evaluated, options)", select="bootstrap"),
    Fault("M11", ME, '"bump": max(v)}', '"bump": v[0]}', select="bootstrap"),
    Fault("M12", ME, "[50.0 * (1.0 - level), 50.0 * (1.0 + level)]",
          "[25.0 * (1.0 - level), 50.0 * (1.0 + level)]", select="bootstrap"),
    Fault("M13", ME, '"q25": float(np.percentile(a, 25))', '"q25": float(np.percentile(a, 20))',
          select="bootstrap"),
)

FAULTS = CORE + PURE

# The slow suite's share (tests/test_planted_faults.py): one or more faults in every
# compiled kernel, chosen to keep that test near 5 minutes on 2 cores (each fault compiles
# its own copy: 15-30 s on an idle core; those whose test runs the loop, 30-70 s).
# Measured on 2 cores at load average 5.5 (other jobs): 18 faults 5.9 min, 15 faults
# 6.7 min; these 12 are kept (about 15 s per fault measured on a quiet machine).
SLOW_SET = ("F1", "F3", "F4", "F6", "F9", "D1", "C1", "C4", "C7", "C9", "C13", "C15")
SLOW = tuple(f for f in CORE if f.id in SLOW_SET)


def run_fault(fault, python=sys.executable, timeout=600):
    """Plant ``fault`` in a copy of the package, run its test; return ``(rc, seconds, tail)``."""
    with tempfile.TemporaryDirectory(prefix=f"fcls-fault-{fault.id}-") as tmp:
        tmp = Path(tmp)
        shutil.copytree(ROOT / "fcls_cli", tmp / "fcls_cli",
                        ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copytree(ROOT / "tests", tmp / "tests",
                        ignore=shutil.ignore_patterns("__pycache__", "golden"))
        shutil.copy(ROOT / "pyproject.toml", tmp / "pyproject.toml")
        target = tmp / fault.path
        text = target.read_text()
        count = text.count(fault.old)
        if count != 1:
            raise AssertionError(f"{fault.id}: patch text found {count} times in {fault.path}")
        target.write_text(text.replace(fault.old, fault.new))
        env = {**os.environ, "PYTHONPATH": str(tmp), "FCLS_NUMBA_CACHE_DIR": str(tmp / "numba"),
               "NUMBA_CACHE_DIR": str(tmp / "numba"), "PYTHONDONTWRITEBYTECODE": "1"}
        cmd = [python, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", fault.test]
        if fault.select:
            cmd += ["-k", fault.select]
        t0 = time.monotonic()
        r = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True,
                           timeout=timeout, check=False)
        tail = (r.stdout + r.stderr).strip().splitlines()[-1:] or [""]
        return r.returncode, time.monotonic() - t0, tail[0]


def main(argv):
    jobs = 1
    if argv[:1] == ["-j"]:
        jobs, argv = int(argv[1]), argv[2:]
    chosen = [f for f in FAULTS if not argv or f.id in argv]

    def one(f):
        rc, secs, tail = run_fault(f)
        status = "caught" if rc == 1 else f"NOT CAUGHT (rc {rc})"
        print(f"{f.id:4s} {status:18s} {secs:6.1f} s  {f.path}: {tail}", flush=True)
        return rc == 1

    with ThreadPoolExecutor(jobs) as ex:
        results = list(ex.map(one, chosen))
    print(f"{sum(results)}/{len(results)} caught")
    return 0 if all(results) else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
