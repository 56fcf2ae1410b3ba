"""The adaptive resilience mechanism (Sec. III-C) around a running C-JEPA agent.

Robot side: the perception pipeline camera -> T_theta_i (HSV, eq. transformation_selection)
-> T_theta (road mask) -> [VAE repair] -> CarRacing-style observation, a ring of the last
camera frames and the lens check (:mod:`.lens`: the share of nominally-always-road pixels
hidden for K frames in a row). Controller side: the inconsistency detector (CUSUM on
Delta_t, see :mod:`.inconsistency`). When either fires (and ``adapt`` is on), the robot
uploads its frames since the change point once (at least K), and the controller

1. scores every theta_i in Theta by eq. transformation_selection: the frames through
   T_theta_i, filtered from the change-point state with the executed actions, with Delta
   over the last K of them against the imagination; theta* = argmin;
2. if that restores consistency (theta*'s Delta <= the nominal mean mu_0) it switches the
   robot to theta* (a global illumination change, E7);
3. otherwise the change is local (E8): it estimates the obstruction from the last K
   frames, adapts the VAE on a fraction r of D_past for E epochs (eqs. replay_dataset,
   vae_optimization) and puts the VAE into the pipeline. The robot brakes while this runs:
   ``hold`` steps = ceil(modelled compute time / 35 ms), the time modelled as
   samples x epochs x ``seconds_per_sample_epoch`` (by default the rate ``rfwm train-vae``
   measured and stored with the VAE, so runs stay reproducible; the measured wall time of
   the adaptation is reported beside it).

In ``mode`` "auto" the lens check decides first when it saw the change: the whole road
hidden (>= 90 % of the core pixels: a global change) -> step 2, part of it -> step 3.
``mode`` "hsv" / "vae" forces step 2 / 3. After either, C-JEPA continues from the state the
uploaded frames lead to through the new pipeline, and the detector restarts.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
import torch

from rfwm.infra.errors import InputError
from rfwm.link.model import PAYLOAD_BITS
from rfwm.observation import TransformParams, normalize, render_mask, road_mask
from rfwm.resilience.config import MODES, DetectorConfig, ResilienceConfig  # noqa: F401
from rfwm.resilience.hsv import IDENTITY, HSVTransform, apply_hsv, default_theta_set
from rfwm.resilience.inconsistency import InconsistencyDetector, filtered_latents, imagined_latents
from rfwm.resilience.lens import persistent_occlusion, unpack_core
from rfwm.resilience.vae import adaptation_set, estimate_occlusion, fit_vae

RESTART_STEPS = 20  # after a pause the robot needs ~0.7 s to get going: not 'stationary' then
GLOBAL_CHANGE = 0.9  # lens check: this share of the core hidden = the whole road gone (measured: E7 1.0, E8 0.61)


class AdaptiveResilience:
    """Perception pipeline + detector + adaptation for one :class:`CJEPAAgent`.

    Per step: ``perceive(camera)`` gives the observation the robot encodes; after the
    controller acted, ``after_step(agent, executed_action, observed)`` updates the
    detector and adapts when it fires. ``hold`` > 0 while a VAE adaptation runs (the robot
    brakes); ``extra_uplink_bits`` the one-off frame upload of a detection.
    """

    def __init__(
        self,
        agent,
        theta: TransformParams,
        detector: DetectorConfig,
        cfg: ResilienceConfig,
        vae=None,
        past_masks: np.ndarray | None = None,
        theta_set: tuple[HSVTransform, ...] | None = None,
        vae_seconds_per_sample_epoch: float = 0.0,
    ):
        self.agent, self.theta, self.cfg = agent, theta, cfg.validate()
        self.detector_cfg = detector
        self.detector = InconsistencyDetector(agent.model, detector)
        self.vae, self.past_masks = vae, past_masks
        self.cost_per_sample_epoch = (
            cfg.seconds_per_sample_epoch if cfg.seconds_per_sample_epoch is not None else vae_seconds_per_sample_epoch
        )
        if cfg.adapt and cfg.mode == "vae" and vae is None:
            raise InputError("resilience mode 'vae' needs a VAE (rfwm train-vae)")
        self.theta_set = theta_set or default_theta_set()
        self.lens_core = None if detector.lens_core is None else unpack_core(detector.lens_core)
        self.road_frequency = past_masks.mean(axis=0) if past_masks is not None else None
        self._vae_initial = None if vae is None else {k: v.clone() for k, v in vae.state_dict().items()}
        self.reset()

    def reset(self) -> None:
        self.hsv = IDENTITY
        self.vae_active = False
        self.frames: deque = deque(maxlen=max(self.detector_cfg.history, self.detector_cfg.window))
        self.recent_masks: deque = deque(maxlen=self.detector_cfg.window)
        self.last_occlusion = float("nan")
        self.detector.reset()
        self.hold = 0
        self.restarting = 0
        self.cooldown = 0
        self.events: list[dict] = []
        self.last_delta = float("nan")
        self.last_statistic = 0.0
        self.detected = False
        self.extra_uplink_bits = 0
        self.rng = np.random.default_rng(self.cfg.seed)
        if self._vae_initial is not None:  # every run starts from the nominal VAE
            self.vae.load_state_dict(self._vae_initial)
            self.vae.eval()

    # -- robot side ----------------------------------------------------------------------
    def masks(self, cameras: np.ndarray, hsv: HSVTransform | None = None, repair: bool | None = None) -> np.ndarray:
        """Road masks of camera frames (..., H, W, 3) through the pipeline."""
        m = road_mask(apply_hsv(cameras, self.hsv if hsv is None else hsv), self.theta)
        if self.vae_active if repair is None else repair:
            m = self.vae.repair(m)
        return m

    def perceive(self, camera: np.ndarray) -> np.ndarray:
        self.frames.append(camera)
        mask = self.masks(camera)
        self.recent_masks.append(mask)
        return render_mask(mask, self.theta.car)

    def lens_check(self) -> float:
        """The robot's persistent-occlusion share over the last K masks (NaN if off or
        fewer than K frames)."""
        if self.lens_core is None or len(self.recent_masks) < self.detector_cfg.window:
            return float("nan")
        return persistent_occlusion(np.stack(self.recent_masks), self.lens_core)

    # -- controller side -----------------------------------------------------------------
    def after_step(self, agent, action_onehot: torch.Tensor, observed: bool, step: int) -> None:
        self.detected = False
        self.extra_uplink_bits = 0
        self.restarting = max(0, self.restarting - 1)
        if self.hold > 0:
            self.hold -= 1
            if self.hold == 0:
                self.restarting = RESTART_STEPS
            self.last_delta = float("nan")
            self.last_occlusion = float("nan")
            return
        self.last_delta = self.detector.push(agent.h, agent.z, agent.post_probs, action_onehot, observed)
        self.last_statistic = self.detector.statistic
        self.last_occlusion = self.lens_check()
        if self.cooldown > 0:
            self.cooldown -= 1
            return
        lens = (
            self.detector.steps > self.detector_cfg.warmup and self.last_occlusion >= self.detector_cfg.lens_threshold
        )
        if not (self.detector.fired or lens):
            return
        self.detected = True
        event = {
            "step": step,
            "delta": self.last_delta,
            "statistic": self.detector.statistic,
            "action": "none",
            "trigger": "delta" if self.detector.fired else "lens",
            "occlusion": self.last_occlusion,
        }
        self.events.append(event)
        if not self.cfg.adapt or sum(e["action"] != "none" for e in self.events) >= self.cfg.max_adaptations:
            self.detector.reset(warmup=False)
            self.cooldown = self.detector_cfg.window
            return
        # frames since the estimated change point (at least K; the anchor state there is
        # still nominal): uploaded once, scored and used to re-sync C-JEPA
        n = min(
            max(self.detector.since_change, self.detector_cfg.window), len(self.frames), len(self.detector.states) - 1
        )
        self.extra_uplink_bits = PAYLOAD_BITS["image"] * n
        t0 = time.perf_counter()
        frames = np.stack(list(self.frames)[-n:])
        h0, z0, actions, _ = self.detector.window(n)
        event["change_point_step"] = step - n
        scores, states = self.score_pipelines(h0, z0, actions, frames, [(t, False) for t in self.theta_set])
        best = int(np.argmin(scores))
        event.update(
            theta=self.theta_set[best].to_dict(),
            theta_score=float(scores[best]),
            identity_score=float(scores[0]),
            selection_s=time.perf_counter() - t0,
        )
        # consistency restored: theta*'s inconsistency is within the nominal range
        restored = scores[best] <= self.restored_level
        event["restored"] = bool(restored)
        use_hsv = self.cfg.mode == "hsv" or (self.cfg.mode == "auto" and self._auto_picks_hsv(restored, event))
        if restored and self.theta_set[best] == self.hsv:
            event["action"] = "none"  # the current pipeline is consistent: a false alarm
        elif use_hsv:
            self.hsv = self.theta_set[best]
            event["action"] = "hsv"
            self._resync(*states[best])
        else:
            self._adapt_vae(frames, h0, z0, actions, event)
        self.detector.reset(warmup=False)
        self.cooldown = self.detector_cfg.window

    def _auto_picks_hsv(self, restored: bool, event: dict) -> bool:
        """Auto mode: what kind of change is it? The lens check tells a global one (the
        whole road gone from the core pixels: illumination, E7) from a local one (part of it
        hidden for K frames: an obstruction, E8); without that evidence, HSV when theta*
        restores consistency, else the VAE."""
        if self.vae is None:
            return True
        hidden = self.last_occlusion  # this step's lens check (after_step)
        if np.isfinite(hidden) and hidden >= self.detector_cfg.lens_threshold:
            event["change"] = "global" if hidden >= GLOBAL_CHANGE else "local"
            return hidden >= GLOBAL_CHANGE
        return restored

    @property
    def restored_level(self) -> float:
        """A pipeline counts as consistent when its window Delta is at most the nominal mean
        mu_0 (CUSUM; measured: the right HSV theta under E7 scores 3.2-3.9 against mu_0 =
        4.8, HSV candidates under E8's mud 4.6-5.4), or below delta (``statistic="delta"``)."""
        d = self.detector_cfg
        return d.mu0 if d.statistic == "cusum" else d.threshold

    def score_pipelines(self, h0, z0, actions, frames, pipelines) -> tuple[np.ndarray, list]:
        """Eq. transformation_selection for each (hsv, repair) pipeline over the n frames
        since the change point: the frames before the last K are filtered through the
        pipeline from the anchor state (h0, z0) (each candidate reaches t-K on its own
        evidence), then Delta over the last K frames against the imagination from there,
        i.e. the inconsistency the detector would have measured with that pipeline in
        place. ``actions`` (n, 1, A) are the executed a_{c..t-1}. Returns the scores (M,)
        and the states [(h, z)] after all n frames."""
        model = self.agent.model
        n, M = len(frames), len(pipelines)
        K = min(self.detector_cfg.window, n)
        latent = self.detector_cfg.latent
        obs = np.stack([render_mask(self.masks(frames, hsv, repair), self.theta.car) for hsv, repair in pipelines])
        with torch.no_grad():
            x = model.encoder(torch.from_numpy(normalize(obs.reshape((M * n,) + obs.shape[2:]))))
            x = x.reshape(M, n, -1).transpose(0, 1)  # (n, M, E)
            acts = actions.expand(n, M, actions.shape[-1])
            h, z = h0.expand(M, -1), z0.expand(M, -1)
            if n > K:
                _, h, z = filtered_latents(model, h, z, acts[: n - K], x[: n - K], latent)
            z_hat = imagined_latents(model, h, z, acts[n - K :], latent)  # (K, M, S)
            seen, h, z = filtered_latents(model, h, z, acts[n - K :], x[n - K :], latent)
        alpha = torch.as_tensor(
            self.detector.alpha[:K] * (self.detector.alpha.sum() / self.detector.alpha[:K].sum()), dtype=seen.dtype
        )[:, None]
        scores = (alpha * torch.linalg.vector_norm(seen - z_hat, dim=-1)).sum(0).numpy()
        return scores.astype(np.float64), [(h[i : i + 1], z[i : i + 1]) for i in range(M)]

    def _resync(self, h, z) -> None:
        """C-JEPA continues from the state the new pipeline's frames lead to."""
        self.agent.h, self.agent.z = h.clone(), z.clone()

    def _adapt_vae(self, frames, h0, z0, actions, event) -> None:
        # the obstruction from the last K frames only: the change-point estimate can lie a
        # few steps before the onset, and one clean frame would hide every obstructed pixel
        cur = self.masks(frames[-self.detector_cfg.window :], repair=False)
        occ = estimate_occlusion(cur, self.road_frequency)
        inputs, targets = adaptation_set(self.past_masks, occ, self.cfg.ratio, self.rng)
        t0 = time.perf_counter()
        fit_vae(self.vae, inputs, targets, self.cfg.epochs, seed=int(self.rng.integers(2**31)))
        wall = time.perf_counter() - t0
        self.vae_active = True
        modelled = len(inputs) * self.cfg.epochs * self.cost_per_sample_epoch
        self.hold = int(math.ceil(modelled / self.cfg.step_s - 1e-9))
        scores, states = self.score_pipelines(h0, z0, actions, frames, [(self.hsv, True)])
        self._resync(*states[0])
        event.update(
            action="vae",
            occluded_fraction=float(occ.mean()),
            samples=len(inputs),
            epochs=self.cfg.epochs,
            adaptation_wall_s=wall,
            adaptation_modelled_s=modelled,
            hold_steps=self.hold,
            repaired_score=float(scores[0]),
        )

    def summary(self) -> dict:
        """Per-run numbers for metrics.json."""
        first = next((e for e in self.events if e["action"] != "none"), None)
        return {
            "detections": len(self.events),
            "adaptations": sum(e["action"] != "none" for e in self.events),
            "first_detection_step": self.events[0]["step"] if self.events else None,
            "first_adaptation": first,
            "hsv": self.hsv.to_dict(),
            "vae_active": self.vae_active,
            "adaptation_wall_s": float(
                sum(e.get("adaptation_wall_s", 0.0) + e.get("selection_s", 0.0) for e in self.events)
            ),
            "interruption_steps": int(sum(e.get("hold_steps", 0) for e in self.events)),
        }
