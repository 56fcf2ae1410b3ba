"""Running a trained C-JEPA: online filtering and acting, per-step latents, imagination."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from rfwm.cjepa.fast_step import FastEncoder, FastRSSM, argmax_rows, onehot_indices, same_state
from rfwm.cjepa.networks import CJEPA
from rfwm.observation import normalize


class CJEPAAgent:
    """Keeps (h_t, z_t) across steps. ``observe(obs)`` folds in the image seen after the
    previous action (and sets ``surprise`` = KL(posterior || prior) of that image, nats);
    ``act()`` picks a_t; ``imagine_step()`` advances on the prior when no observation
    arrives (a skipped uplink).

    A deterministic agent runs everything but the image encoder through
    :class:`rfwm.cjepa.fast_step.FastRSSM` and encodes 64x64 images with
    :class:`rfwm.cjepa.fast_step.FastEncoder` (numba; the model's weights are copied at
    construction: make a new agent after training the model further). A stochastic
    agent, or a state that is not one-hot (set from outside), goes through PyTorch.
    ``h``, ``z`` and ``prev_action`` stay torch tensors (1, ...) either way."""

    def __init__(self, model: CJEPA, deterministic: bool = True):
        self.model, self.deterministic = model.eval(), deterministic
        self._traced: dict[int, torch.jit.ScriptModule] = {}
        self.fast = FastRSSM(model) if deterministic else None
        self._encoder = FastEncoder(model)
        self._worker = None  # ImaginationWorker, made by prefetch_imagination
        self._prefetched = None  # the inputs of the worker's pending job
        n_act = model.cfg.actions
        self._onehot_actions = [F.one_hot(torch.tensor([a]), n_act).float() for a in range(n_act)]
        self.reset()

    def reset(self) -> None:
        self.h, self.z = self.model.rssm.initial(1)
        self.prev_action = torch.zeros(1, self.model.cfg.actions)
        self.first = True
        self.surprise = 0.0
        self.post_probs = None
        # (tensor, its class indices / action index / float32 array)
        self._known_z = self._known_a = self._known_h = (None, None)
        self._imagined = None
        self._drop_prefetched()

    def _fast_state(self):
        """(h (D,), z indices (G,), previous action or -1) for FastRSSM, or None."""
        if self.fast is None:
            return None
        c = self.model.cfg
        # indices of the tensors this agent set itself are known (it never changes a
        # tensor in place); others (a reset, or a state set from outside) are read off
        # the one-hot vectors
        if self._known_z[0] is not self.z:
            self._known_z = (self.z, onehot_indices(self.z[0].detach().numpy(), c.groups, c.classes))
        if self._known_a[0] is not self.prev_action:
            a_idx = onehot_indices(self.prev_action[0].detach().numpy(), 1, c.actions)
            self._known_a = (self.prev_action, None if a_idx is None else int(a_idx[0]))
        if self._known_h[0] is not self.h:
            self._known_h = (self.h, np.ascontiguousarray(self.h[0].detach().numpy(), dtype=np.float32))
        z_idx, a = self._known_z[1], self._known_a[1]
        if z_idx is None or a is None:
            return None
        return self._known_h[1], z_idx, a

    def _set_state(self, h: np.ndarray, z_idx: np.ndarray) -> None:
        c = self.model.cfg
        self.h = torch.from_numpy(h)[None]
        self._known_h = (self.h, h)
        z = np.zeros((c.groups, c.classes), dtype=np.float32)
        z[np.arange(c.groups), z_idx] = 1.0
        self.z = torch.from_numpy(z.reshape(1, -1))
        self._known_z = (self.z, z_idx)

    def _encode(self, obs: np.ndarray) -> torch.Tensor:
        """E(o_t) (1, embed): the numba encoder for 64x64 RGB images, else PyTorch."""
        if obs.shape == (64, 64, 3) and obs.dtype == np.uint8:
            return torch.from_numpy(self._encoder(obs))[None]
        return self.model.encoder(torch.from_numpy(normalize(obs[None])))

    @torch.no_grad()
    def observe(self, obs: np.ndarray) -> None:
        m = self.model
        x = self._encode(obs)
        if self.first:
            self.h, self.z = m.rssm.initial(1)
            self.prev_action = torch.zeros(1, m.cfg.actions)  # new tensors: see _fast_state
        state = self._fast_state()
        if state is not None:
            h, prior = self._next_step(state)
            post = self.fast.posterior(h, x[0].numpy())
            probs = np.exp(post)
            self.surprise = float((probs * (post - prior)).sum())
            self.post_probs = torch.from_numpy(probs.reshape(1, -1))
            self._set_state(h, argmax_rows(post))
            self.first = False
            return
        self.h = m.rssm.step_deter(self.h, self.z, self.prev_action)
        post, prior = m.rssm.posterior(self.h, x), m.rssm.prior(self.h)
        # how wrong the prediction of this observation was: KL(posterior || prior), nats
        self.surprise = float((post.exp() * (post - prior)).sum())
        self.post_probs = post.exp().flatten(-2)  # (1, groups*classes), the detector's z
        self.z = m.rssm.sample(post, self.deterministic)
        self.first = False

    @torch.no_grad()
    def imagine_step(self) -> None:
        state = self._fast_state()
        if state is not None:
            h, prior = self._next_step(state)
            self._set_state(h, argmax_rows(prior))
        else:
            m = self.model
            self.h = m.rssm.step_deter(self.h, self.z, self.prev_action)
            self.z = m.rssm.sample(m.rssm.prior(self.h), self.deterministic)
        self.first = False

    def set_prev_action(self, action: int) -> None:
        """The action actually executed (conditions the next step): a_{t} as one-hot (one
        shared tensor per action: state tensors are never changed in place)."""
        self.prev_action = self._onehot_actions[int(action)]
        self._known_a = (self.prev_action, int(action))

    @torch.no_grad()
    def act(self) -> int:
        state = self._fast_state()
        if state is not None:
            a = self.fast.act(state[0], state[1])
        else:
            dist = self.model.policy(self.model.features(self.h, self.z))
            a = int(dist.probs.argmax(-1)) if self.deterministic else int(dist.sample())
        self.set_prev_action(a)
        return a

    @property
    def latents(self) -> tuple[np.ndarray, np.ndarray]:
        return self.h[0].numpy().copy(), self.z[0].numpy().copy()

    @staticmethod
    def _copy_state(state):
        return state[0].copy(), state[1].copy(), state[2]

    @staticmethod
    def _same_state(state, other) -> bool:
        return other is not None and state[2] == other[2] and same_state(state[0], state[1], other[0], other[1])

    def _next_step(self, state) -> tuple[np.ndarray, np.ndarray]:
        """h_{t+1} = f(h_t, z_t, a_t) and the prior's log-probabilities (G, C) at it: from the
        last imagination's first step when it started from this very state (the same numba
        operations on the same inputs, so the same bits), else computed."""
        im = self._imagined
        if im is not None and im[1].shape[0] > 0 and self._same_state(state, im[0]):
            return im[1][0].copy(), self.fast.log_probs(im[4][0])
        h = self.fast.step_deter(*state)
        return h, self.fast.prior(h)

    def _rollout_request(self, state, steps: int):
        """What :meth:`_fast_rollout` has to imagine from ``state``: None when the kept
        rollout is the answer as it is, else (h, z, action, n) for ``imagine_raw`` and
        whether it only extends the kept rollout by its new last step."""
        im = self._imagined
        if im is not None and im[1].shape[0] == steps and steps > 0:
            start, hs, zs, acts, _, _ = im
            if self._same_state(state, start):
                return None
            if self._same_state(state, (hs[0], zs[0], int(acts[0]))):
                return (hs[-1], zs[-1], int(acts[-1]), 1), True
        return (state[0], state[1], state[2], steps), False

    def _drop_prefetched(self) -> None:
        """Wait for a background result that will never be taken, and drop it."""
        if self._prefetched is not None:
            self._prefetched = None
            self._worker.result()

    def _imagine_raw(self, request):
        """``imagine_raw(*request)``: the background result when it was started for these
        very inputs (:meth:`prefetch_imagination`), else computed here."""
        pending, self._prefetched = self._prefetched, None
        if pending is not None:
            result = self._worker.result()
            h, z, a, n = request
            if pending[2:] == (a, n) and same_state(pending[0], pending[1], h, z):
                return result
        return self.fast.imagine_raw(*request)

    def _fast_rollout(self, state, steps: int):
        """FastRSSM imagination from ``state`` with reuse: the same start state returns the
        kept rollout, and a start state equal to the kept rollout's first imagined step
        (h, z and action: what follows a skipped uplink) shifts it by one and imagines
        only the new last step. Every step is the same deterministic numba computation
        from the same inputs, so the result is bit-identical to a fresh rollout. Returns
        [start, hs, zs, acts, raw prior logits, first entropy or None until asked]."""
        todo = self._rollout_request(state, steps)
        if todo is None:
            return self._imagined
        request, shift = todo
        h1, z1, a1, r1 = self._imagine_raw(request)
        if shift:
            _, hs, zs, acts, raws, _ = self._imagined
            h1, z1, a1, r1 = (
                np.concatenate([hs[1:], h1]),
                np.concatenate([zs[1:], z1]),
                np.concatenate([acts[1:], a1]),
                np.concatenate([raws[1:], r1]),
            )
        self._imagined = [self._copy_state(state), h1, z1, a1, r1, None]
        return self._imagined

    def prefetch_imagination(self, steps: int) -> None:
        """Start, on a background thread, the imagination that ``imagine_ahead(steps)``
        from the current state will need; it runs while the caller goes on, and the next
        rollout of these very inputs takes its result (any other waits for it and drops
        it). A no-op for a PyTorch-path agent or when the kept rollout already answers.
        The thread stays until :meth:`close_background`."""
        state = self._fast_state()
        if state is None or steps <= 0:
            return
        todo = self._rollout_request(state, steps)
        if todo is None:
            return
        self._drop_prefetched()
        if self._worker is None or self._worker.max_steps < steps or self._worker.fast is not self.fast:
            self.close_background()
            from rfwm.cjepa.imagination_worker import ImaginationWorker

            self._worker = ImaginationWorker(self.fast, max(steps, 8))
        h, z, a, n = todo[0]
        self._worker.start(h, z, a, n)
        self._prefetched = (h.copy(), z.copy(), a, n)

    def close_background(self) -> None:
        """Stop the background imagination thread, if any (a pending result is dropped)."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None
        self._prefetched = None

    def _rollout(self, steps: int, entropy: bool = True):
        """(h (steps, D), z class indices (steps, G), actions (steps,), first prior's
        entropy) of a ``steps``-step imagination from the current state with the policy's
        modes: FastRSSM (reused across steps, see :meth:`_fast_rollout`), or a frozen
        TorchScript trace kept per agent. The returned tensors share memory with the kept
        rollout: callers copy before changing them (imagine_ahead does). ``entropy=False``:
        the FastRSSM path skips the entropy (None unless an earlier call computed it)."""
        state = self._fast_state()
        if state is not None:
            im = self._fast_rollout(state, steps)
            if im[5] is None and entropy:
                im[5] = self.fast.entropy(im[4][0]) if steps > 0 else 0.0
            return torch.from_numpy(im[1]), torch.from_numpy(im[2]), torch.from_numpy(im[3]), im[5]
        fn = self._traced.get(steps)
        if fn is None:
            import warnings

            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # TracerWarning / trace deprecation notice
                fn = torch.jit.freeze(
                    torch.jit.trace(
                        _Imagination(self.model, steps).eval(), (self.h, self.z, self.prev_action), check_trace=False
                    ).eval()
                )
            self._traced[steps] = fn
        with torch.inference_mode():
            hs, zs, acts, entropy = fn(self.h, self.z, self.prev_action)
        return hs, zs, acts, float(entropy)

    def imagine_ahead(self, steps: int, entropy: bool = True) -> tuple[np.ndarray, np.ndarray, float | None]:
        """The controller's own forecast from the current state, without changing it: the
        next ``steps`` states (h, z)_{t+k}, k = 1..steps, imagined with the previous action
        first and then the policy's own (deterministic) actions. Returns h (steps, D)
        float32, z class indices (steps, groups) uint8, and the mean entropy (nats) of the
        first imagined prior's categoricals (``entropy=False``: not computed where that
        saves work, then it may be None)."""
        hs, zs, _, entropy = self._rollout(steps, entropy)
        return hs.numpy().copy(), zs.numpy().astype(np.uint8), entropy

    def action_plan(self, steps: int) -> list[int]:
        """After :meth:`act`: the actions the policy would take in the next ``steps`` steps
        in imagination (a_{t+1}, ..), what the robot runs if the downlink drops."""
        return [int(a) for a in self._rollout(steps, entropy=False)[2]] if steps > 0 else []


class _Imagination(torch.nn.Module):
    """``steps`` prior steps from (h, z, a) with the actor's modes (deterministic), as one
    traceable module: h (steps, D), z class indices (steps, G), actions (steps,), and the
    entropy (nats, mean over groups) of the first prior."""

    def __init__(self, model: CJEPA, steps: int):
        super().__init__()
        self.model, self.steps = model, steps

    def forward(self, h, z, a):
        m = self.model
        c = m.cfg
        hs, zs, acts = [], [], []
        entropy = torch.zeros(())
        for k in range(self.steps):
            h = m.rssm.step_deter(h, z, a)
            logits = m.rssm.prior(h)
            if k == 0:
                entropy = -(logits.exp() * logits).sum(-1).mean()
            idx = logits.argmax(-1)
            z = F.one_hot(idx, c.classes).to(h.dtype).flatten(-2)
            act = m.actor(m.features(h, z)).argmax(-1)
            a = F.one_hot(act, c.actions).to(h.dtype)
            hs.append(h[0])
            zs.append(idx[0])
            acts.append(act[0])
        return torch.stack(hs), torch.stack(zs), torch.stack(acts), entropy


class CJEPAPolicy:
    """Adapter for :func:`rfwm.sim_bridge.robot.rollout.run_episode`: observe the image, then act."""

    def __init__(self, model: CJEPA, deterministic: bool = True):
        self.agent = CJEPAAgent(model, deterministic)

    def reset(self) -> None:
        self.agent.reset()

    def act(self, obs: np.ndarray, info: dict) -> int:
        self.agent.observe(obs)
        return self.agent.act()


@torch.no_grad()
def episode_latents(model: CJEPA, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posterior latents for every observation of an episode: ``obs`` (T+1, 64, 64, 3),
    ``actions`` (T,) -> h (T+1, D), z (T+1, S) float32 (deterministic posterior samples)."""
    model.eval()
    x = model.encoder(torch.from_numpy(normalize(obs)))[:, None]  # (T+1, 1, E)
    prev = np.concatenate([[-1], np.asarray(actions, dtype=np.int64)])
    prev_t = torch.from_numpy(prev)
    onehot = F.one_hot(prev_t.clamp(min=0), model.cfg.actions).float() * (prev_t >= 0).unsqueeze(-1).float()
    first = torch.zeros(len(prev), 1, dtype=torch.bool)
    first[0] = True
    h, z, _, _ = model.rssm.observe(x, onehot[:, None], first, deterministic=True)
    return h[:, 0].numpy(), z[:, 0].numpy()


@torch.no_grad()
def imagine(
    model: CJEPA, h: np.ndarray, z: np.ndarray, actions: np.ndarray, deterministic: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """k-step open-loop imagination: from (h_t, z_t) (D,), (S,) and actions a_t..a_{t+K-1}
    (K,) -> h, z (K, D), (K, S): the prior states z_hat_{t+k|t}, k = 1..K."""
    a = F.one_hot(torch.as_tensor(np.asarray(actions, dtype=np.int64)), model.cfg.actions).float()[:, None]
    hs, zs = model.rssm.imagine(torch.as_tensor(h)[None], torch.as_tensor(z)[None], a, deterministic)
    return hs[:, 0].numpy(), zs[:, 0].numpy()


@torch.no_grad()
def imagined_latents(
    model: CJEPA, h: np.ndarray, z: np.ndarray, actions: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop imagination from every step of an episode, as the controller sees it at t.

    ``h`` (T+1, D), ``z`` (T+1, S) posterior latents; ``actions`` (T,) the actions taken
    (a_t follows observation t; past the end the last action is repeated). Returns
    h_hat (T+1, H, D) float32 and z_hat (T+1, H, groups) uint8 class indices of
    (h, z)_{t+k|t}, k = 1..H (deterministic prior modes).
    """
    model.eval()
    n = h.shape[0]
    a = np.asarray(actions, dtype=np.int64)
    a = np.concatenate([a, np.full(horizon + 1, a[-1] if a.size else 0, dtype=np.int64)])
    idx = np.arange(n)[:, None] + np.arange(horizon)[None, :]  # a_{t+k-1}, k = 1..H
    onehot = F.one_hot(torch.from_numpy(a[idx].T.copy()), model.cfg.actions).float()  # (H, T+1, A)
    hs, zs = model.rssm.imagine(
        torch.from_numpy(np.asarray(h, np.float32)),
        torch.from_numpy(np.asarray(z, np.float32)),
        onehot,
        deterministic=True,
    )
    c = model.cfg
    z_idx = zs.reshape(horizon, n, c.groups, c.classes).argmax(-1)
    return hs.permute(1, 0, 2).numpy(), z_idx.permute(1, 0, 2).numpy().astype(np.uint8)


def z_indices(model: CJEPA, z: np.ndarray) -> np.ndarray:
    """One-hot z (..., groups*classes) -> class indices (..., groups) uint8."""
    c = model.cfg
    return np.asarray(z).reshape(z.shape[:-1] + (c.groups, c.classes)).argmax(-1).astype(np.uint8)


def episode_latent_arrays(model: CJEPA, obs: np.ndarray, actions: np.ndarray, horizon: int) -> dict[str, np.ndarray]:
    """What ``rfwm latents`` stores per episode: h, z (posterior, float32) and the
    imagination h_imag (T+1, H, D) float16, z_imag (T+1, H, groups) uint8."""
    h, z = episode_latents(model, obs, actions)
    hi, zi = imagined_latents(model, h, z, actions, horizon)
    return {"h": h.astype(np.float32), "z": z.astype(np.float32), "h_imag": hi.astype(np.float16), "z_imag": zi}
