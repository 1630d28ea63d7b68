"""vs (with Fs) from the stick-slip of a hunting stick: multiple shooting from stuck states.

Where the Stribeck curve's negative slope exceeds what the 1 kHz PI loop can damp, the
stick in ``cosine_position`` does not slide steadily: it sticks and slips. Each slip is
a short, well-defined experiment of its own. From the logged state at the last stuck
sample (position, velocity, the bristle deflection ``z = Km u / sigma0`` that holds
the torque at rest, and the PI integrator ``I = u_fb - K e`` that the log implies), the
closed loop is simulated over the slip, with the logged reference and the logged tacho
noise (``v_m - v_hat``, the smoother's estimate) fed back as it was, and compared with
the logged velocity (with a noisy tacho: with the logged encoder position, the clean
sensor, and averaged over the best-fitting KEEP_FRACTION of the slips: with the noise
fed back, a few slips take the other branch, re-sticking a sample sooner or later than
the log did, and their error no parameter removes). The slips' error ``C`` is sharp
in (Fs, vs) but lies along a narrow valley; the ramps' breakaway moments give
``Fs(vs)`` (step 2, by simulation), and ``C(vs) = C(Fs(vs), vs)`` has its minimum at vs.
"""

from __future__ import annotations

import numpy as np

from fcls_cli import loop as L
from fcls_cli.compensators import COMPENSATORS
from fcls_cli.model import friction
from fcls_cli.model.plant import builtin_load

STUCK_FRACTION = 0.02  # stuck: |v| below this fraction of the reference's peak speed
STUCK_SAMPLES = 3  # ... for this many samples
MAX_SLIP_S = 0.2  # a slip window ends at the next stuck run or after this long
# noisy tacho: the error is the mean over this fraction of the slips, the best-fitting ones
KEEP_FRACTION = 0.8


class SlipWindows:
    """The slips of one closed-loop experiment log, ready to be re-simulated.

    Parameters
    ----------
    exp : pipeline.Experiment
        The conditioned ``cosine_position`` log (needs ``v_ref``, ``x_ref``, ``u_fb``).
    cfg : dict
        The configuration that repeats it (``pipeline.experiment_config``).
    """

    def __init__(self, exp, cfg):
        s = exp.log.signals
        missing = [k for k in ("v_ref", "x_ref", "u_fb") if k not in s]
        if missing:
            raise ValueError(f"needs {', '.join(missing)} to re-simulate the slips")
        self.signals = s
        self.cfg = cfg
        dt = 1.0 / cfg["run"]["sample_rate_hz"]
        n = len(s["t"])
        ref = L.build_reference(cfg, L.sample_times(cfg))
        if ref.mode == "open_loop" or len(ref.v_ref) != n:
            raise ValueError("not a closed-loop experiment of the log's length")
        comp = COMPENSATORS["none"](cfg["compensator"], cfg["plant"], dt, ref.period)
        self.comp = comp
        self.comp_p, self.comp_s = comp.pack()
        self.ctrl_p = L.pack_controller(cfg["controller"], dt, ref.mode)
        self.sens_p = L.pack_sensors(cfg["sensors"], dt)
        self.safe_p = np.array([0.0, np.inf, np.inf])
        self.refs = np.ascontiguousarray(np.vstack([ref.v_ref, ref.x_ref, ref.a_ref]), float)
        self.u_ff = np.asarray(ref.u_ff, float)
        # the tacho noise as logged, so the simulated loop reacts to it as the real one did
        # (with a clean tacho none: the smoother's own error in a violent slip is no noise)
        self.noise = np.ascontiguousarray(s["v_m"] - exp.v if exp.noisy
                                          else np.zeros(n), float)
        self.load_p = L.pack_load(cfg["disturbances"])
        self.out = np.zeros((len(L.SIGNALS), n))
        self.tr = np.zeros((0, n))
        ctrl = cfg["controller"]
        vcmd = s["v_ref"] + (ctrl["Kx"] * (s["x_ref"] - s["x_m"]) if ref.mode == "position"
                             else 0.0)
        self.integ = s["u_fb"] - ctrl["K"] * (vcmd - s["v_m"])  # the loop's I before sample k
        stuck = np.abs(exp.v) < STUCK_FRACTION * max(float(np.max(np.abs(s["v_ref"]))), 1e-12)
        run = np.convolve(stuck.astype(float), np.ones(STUCK_SAMPLES), mode="full")[:n]
        held = run >= STUCK_SAMPLES - 0.5  # stuck for the last STUCK_SAMPLES samples
        max_n = int(MAX_SLIP_S / dt)
        wins, k = [], STUCK_SAMPLES
        while k < n - 2:
            if held[k] and not stuck[k + 1]:
                j = k + 1
                while j < n - 1 and j - k < max_n and not held[j]:
                    j += 1
                wins.append((k, j + 1))
                k = j
            k += 1
        if len(wins) < 3:
            raise ValueError(f"only {len(wins)} slips from a stuck state (need 3)")
        self.windows = wins
        # a noisy tacho's own noise dominates a velocity error: compare the encoder position
        self.by_position = bool(exp.noisy)
        if self.by_position:  # normalised by the slips' mean square travel
            self.scale = float(np.mean(np.concatenate(
                [s["x_m"][a:b] - s["x_m"][a] for a, b in wins]) ** 2))
        else:
            self.scale = float(np.mean(np.concatenate([s["v_m"][a:b] for a, b in wins]) ** 2))

    def errors(self, plant):
        """Mean squared error per slip, relative to the slips' mean square.

        The error is in velocity (``v_m``), or with a noisy tacho in encoder position
        (``x_m``, relative to the slips' mean square travel).
        """
        p = friction.pack(plant)
        s = self.signals
        km, s0 = plant["Km"], plant["sigma0"]
        ev = np.zeros(3)
        out = np.empty(len(self.windows))
        sig = L.S_XM if self.by_position else L.S_VM
        logged = s["x_m"] if self.by_position else s["v_m"]
        for i, (k0, k1) in enumerate(self.windows):
            ls = np.zeros(L.N_LOOPSTATE)
            ls[L.L_X], ls[L.L_V] = s["x_m"][k0], s["v_m"][k0] - self.noise[k0]
            ls[L.L_Z] = km * s["u"][k0 - 1] / s0  # at rest the bristles hold the torque
            ls[L.L_I], ls[L.L_UPREV] = self.integ[k0], s["u"][k0 - 1]
            ev[:] = 0.0
            L.run_loop(k0, k1, p, self.ctrl_p, self.sens_p, self.safe_p, self.refs, self.u_ff,
                       self.noise, builtin_load, self.load_p, self.comp.kernel, self.comp_p,
                       self.comp_s, self.tr, self.out, ls, ev)
            done = int(ev[0])
            err = self.out[sig, k0:done] - logged[k0:done]
            out[i] = float(np.mean(err * err)) if done > k0 else np.inf
            if done < k1:  # diverged or tripped: as bad as can be
                out[i] = np.inf
        return out / max(self.scale, 1e-30)

    def aggregate(self, errors):
        """The slips' error from their :meth:`errors`: the mean, or with a noisy tacho
        the mean of the best KEEP_FRACTION of them (inf if any slip diverged)."""
        e = np.asarray(errors, float)
        if not self.by_position or not np.all(np.isfinite(e)):
            return float(np.mean(e))
        keep = max(1, int(round(KEEP_FRACTION * len(e))))
        return float(np.mean(np.sort(e)[:keep]))

    def cost(self, plant):
        """The slips' error at ``plant`` (:meth:`aggregate` of :meth:`errors`)."""
        return self.aggregate(self.errors(plant))
