"""DDPG: stable-baselines3's actor-critic on one-step episodes (state = target, action = configuration).

* Environment: :class:`TargetReachEnv`, a gymnasium env whose episode is one step: it shows a
  training target's features, takes a configuration scaled to [−1, 1] and pays
  ``−(distance + constraint penalties)`` — the same scenario loss RobKiNet descends.
* Replay buffer: filled with 20,000 transitions of uniformly random actions before the first
  epoch; each epoch then adds 512 transitions from the actor with Gaussian exploration noise.
* Gradient steps per epoch: ``ceil(n_train / batch_size)`` — the same number RobKiNet and the
  ANN take per epoch — each one critic and one actor update.
* Answers: the actor, deterministic (no noise).

Needs the ``rl`` extra (``pip install 'robkinet[rl]'``).
"""

from __future__ import annotations

import json
import math

import numpy as np
import torch

from ..errors import InvalidInputError, RobkinetError
from .base import Sampler

__all__ = ["DDPGSampler", "make_env", "INITIAL_TRANSITIONS", "TRANSITIONS_PER_EPOCH"]

INITIAL_TRANSITIONS = 20_000
TRANSITIONS_PER_EPOCH = 512


def _rl():
    try:
        import gymnasium
        import stable_baselines3
    except ImportError:
        raise RobkinetError("the ddpg method needs the rl extra: pip install 'robkinet[rl]'"
                            ) from None
    return gymnasium, stable_baselines3


def action_to_config(scenario, action: torch.Tensor) -> torch.Tensor:
    """Actions in [−1, 1]^out_dim → configurations inside the scenario's limits."""
    lo, hi = scenario.limits_like(action)
    return lo + (action.clamp(-1, 1) + 1) * 0.5 * (hi - lo)


def config_to_action(scenario, configs: torch.Tensor) -> torch.Tensor:
    lo, hi = scenario.limits_like(configs)
    return 2 * (configs - lo) / (hi - lo) - 1


def make_env(scenario, targets: torch.Tensor, seed: int):
    """A :class:`TargetReachEnv` over ``targets`` (built lazily: gymnasium is an extra)."""
    gym, _ = _rl()

    class TargetReachEnv(gym.Env):
        """One-step episodes: observe a target's features, act with a configuration."""

        metadata = {"render_modes": []}

        def __init__(self):
            self.scenario, self.targets = scenario, targets.double()
            self.features = scenario.features(self.targets).float().numpy()
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.features.shape[1],),
                                                    np.float32)
            self.action_space = gym.spaces.Box(-1.0, 1.0, (scenario.out_dim,), np.float32)
            #: index of the target the current episode shows
            self.shown = 0

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.shown = int(self.np_random.integers(len(self.targets)))
            return self.features[self.shown], {}

        def step(self, action):
            a = torch.as_tensor(action, dtype=torch.float64)[None]
            q = action_to_config(self.scenario, a)
            # unchecked hook: targets validated at construction (features), q finite and in range
            T = self.targets[self.shown : self.shown + 1]
            reward = -float(self.scenario.loss_unchecked(q, T)[0])
            return self.features[self.shown], reward, True, False, {}

    env = TargetReachEnv()
    env.reset(seed=seed)
    return env


class DDPGSampler(Sampler):
    """The deep-RL baseline, through stable-baselines3's :class:`~stable_baselines3.DDPG`."""

    name = "ddpg"
    label = "DDPG"

    def _build(self):
        if self.config.heads != 1:
            raise InvalidInputError(f"ddpg: heads must be 1 (its actor has one output), "
                                    f"got {self.config.heads}")
        self.model = None  # created with the training targets in the first training_data call

    def _make_model(self, targets: torch.Tensor, fill: bool = True):
        _, sb3 = _rl()
        from stable_baselines3.common.noise import NormalActionNoise

        cfg, scn = self.config, self.scenario
        env = make_env(scn, targets, cfg.seed)
        steps = math.ceil(cfg.n_train / cfg.batch_size)
        dim = scn.out_dim
        self.model = sb3.DDPG(
            "MlpPolicy", env, learning_rate=cfg.lr, batch_size=cfg.batch_size,
            buffer_size=INITIAL_TRANSITIONS + TRANSITIONS_PER_EPOCH * cfg.epochs,
            learning_starts=0, tau=cfg.ddpg_tau, gamma=0.0,  # one-step episodes: no bootstrap
            train_freq=(TRANSITIONS_PER_EPOCH, "step"), gradient_steps=steps,
            action_noise=NormalActionNoise(np.zeros(dim), cfg.ddpg_noise * np.ones(dim)),
            policy_kwargs={"net_arch": list(cfg.hidden)}, seed=cfg.seed, device=self.device,
            verbose=0)
        if fill:
            self._fill_buffer(targets)

    def _fill_buffer(self, targets: torch.Tensor) -> None:
        """The 20,000 uniformly random transitions the buffer starts with."""
        scn = self.scenario
        g = torch.Generator().manual_seed(self.config.seed + 17)
        idx = torch.randint(len(targets), (INITIAL_TRANSITIONS,), generator=g)
        T = targets[idx].double()
        a = torch.rand(INITIAL_TRANSITIONS, scn.out_dim, generator=g, dtype=torch.float64) * 2 - 1
        r = -scn.loss_unchecked(action_to_config(scn, a), T)  # validated targets, in-range actions
        obs = scn.features(T).float().numpy()
        buf = self.model.replay_buffer
        for i in range(INITIAL_TRANSITIONS):
            buf.add(obs[i : i + 1], obs[i : i + 1], a[i : i + 1].float().numpy(),
                    r[i : i + 1].float().numpy(), np.ones(1, dtype=np.float32), [{}])

    def training_data(self, seed):
        data = super().training_data(seed)
        if self.model is None:
            self._make_model(data["targets"])
        return data

    def train_epoch(self, data, generator, on_step=None):
        actor_opt = self.model.actor.optimizer
        counter = {"n": 0}

        def before_actor_step(_opt, _args, _kwargs):
            counter["n"] += 1
            if on_step is not None:
                on_step(self.model.actor)

        hook = actor_opt.register_step_pre_hook(before_actor_step)
        try:
            first = self.model.num_timesteps == 0
            self.model.learn(TRANSITIONS_PER_EPOCH, reset_num_timesteps=first, log_interval=None,
                             progress_bar=False)
        finally:
            hook.remove()
        critic = float(self.model.logger.name_to_value.get("train/critic_loss", float("nan")))
        # samples = minibatch rows consumed by gradient steps (as for every method);
        # transitions = new environment interactions added to the buffer
        return {"loss": critic, "steps": counter["n"],
                "samples": counter["n"] * self.config.batch_size,
                "transitions": TRANSITIONS_PER_EPOCH}

    def propose(self, targets):
        if self.model is None:  # an untrained actor, e.g. for epoch 0
            self._make_model(self.scenario.sample_targets(1, seed=0), fill=False)
        obs = self.scenario.features(targets).float().to(self.model.device)
        with torch.no_grad():
            a = self.model.actor(obs).to(targets)
        return self.scenario.inside_limits(action_to_config(self.scenario, a))

    def q_values(self, targets: torch.Tensor, configs: torch.Tensor) -> torch.Tensor:
        """The critic's Q(target, configuration), ``(n,)`` — for the paper's reward maps."""
        obs = self.scenario.features(targets).float().to(self.model.device)
        act = config_to_action(self.scenario, configs).float().to(self.model.device)
        with torch.no_grad():
            return self.model.critic(obs, act)[0][:, 0].to(targets)

    def state_dict(self):
        m = self.model
        if m is None:
            return {}
        buf = m.replay_buffer
        return {"policy": m.policy.state_dict(),
                "actor_optimizer": m.actor.optimizer.state_dict(),
                "critic_optimizer": m.critic.optimizer.state_dict(),
                "num_timesteps": m.num_timesteps,
                "buffer": {k: torch.from_numpy(getattr(buf, k)[: buf.size()].copy())
                           for k in ("observations", "actions", "rewards", "dones")},
                "rollout": _rollout_state(m)}

    def load_state_dict(self, state):
        if not state:
            return
        if self.model is None:  # loading for answers only
            self._make_model(self.scenario.sample_targets(1, seed=0), fill=False)
        m = self.model
        m.policy.load_state_dict(state["policy"])
        if "actor_optimizer" in state:
            m.actor.optimizer.load_state_dict(state["actor_optimizer"])
            m.critic.optimizer.load_state_dict(state["critic_optimizer"])
            m.num_timesteps = int(state["num_timesteps"])
            buf = m.replay_buffer
            n = len(state["buffer"]["observations"])
            for k, v in state["buffer"].items():
                getattr(buf, k)[:n] = v.numpy()
            buf.next_observations[:n] = buf.observations[:n]
            buf.pos, buf.full = n % buf.buffer_size, n >= buf.buffer_size
            if "rollout" in state:
                _load_rollout_state(m, state["rollout"])

    def model_state(self):
        return {"policy": self.model.policy.state_dict()} if self.model is not None else {}


def _rollout_state(m) -> dict:
    """What stable-baselines3 keeps between ``learn`` calls outside the networks and the buffer,
    so that a resumed run continues bit-identically: numpy's global RNG (exploration noise,
    minibatch indices), the env's RNG (which target each episode shows), the pending observation
    and the counters."""
    # stable-baselines3 draws from numpy's legacy global RNG, so that is the state to keep
    _, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002
    env = m.env.envs[0].unwrapped
    return {"numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                      "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
            "env": json.dumps(env.np_random.bit_generator.state), "env_i": int(env.shown),
            "last_obs": None if m._last_obs is None else torch.from_numpy(np.array(m._last_obs)),
            "n_updates": int(m._n_updates), "episode_num": int(m._episode_num)}


def _load_rollout_state(m, st: dict) -> None:
    r = st["numpy"]
    np.random.set_state(("MT19937", r["keys"].numpy().astype(np.uint32), r["pos"],  # noqa: NPY002
                         r["has_gauss"], r["cached_gaussian"]))
    env = m.env.envs[0].unwrapped
    env.np_random.bit_generator.state = json.loads(st["env"])
    env.shown = st["env_i"]
    if st["last_obs"] is not None and hasattr(m.env.envs[0], "needs_reset"):
        m.env.envs[0].needs_reset = False  # the Monitor wrapper: its episode is under way
    m._last_obs = None if st["last_obs"] is None else st["last_obs"].numpy()
    m._n_updates, m._episode_num = st["n_updates"], st["episode_num"]
