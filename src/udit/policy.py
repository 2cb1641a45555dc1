"""The policies, as LightningModules: a shared base, the diffusion policy, and ACT.

:class:`Policy` holds what every policy shares: its arguments (declared once, here), the
normaliser, the registered observation encoder, the action space, the optimiser and logging, and
acting: ``reset`` and ``act`` keep the observation history and the receding-horizon action queue
(LeRobot's ``select_action``), so a caller only steps the environment. A subclass says how it is
trained (``loss``) and how it produces an action chunk in normalised units (``normalized_chunk``),
takes its own arguments and passes the shared ones on as ``**kwargs``; jsonargparse follows that
``**kwargs`` to this class, so ``--model.<shared>`` flags and ``--help`` list them for every subclass.

:class:`DiffusionPolicy` composes registered components into a noise network, trained with a
registered objective (DDPM's epsilon, or flow matching) and sampled with a registered sampler of
that objective (:mod:`udit.samplers`). :class:`ACTPolicy` regresses the chunk
directly with an encoder-decoder transformer. Every constructor argument is saved as a
hyperparameter, so ``load_policy(path)`` rebuilds a policy that acts.
"""

from __future__ import annotations

import abc
import collections
import inspect
import math
import weakref
from typing import Any, Literal

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from diffusers.optimization import get_cosine_schedule_with_warmup
from torch import Tensor

from udit import actions as actions_lib
from udit import frozen, registry
from udit.chunking import ChunkGeometry
from udit.errors import ArgumentError, ObservationOutOfRange, UditError
from udit.nn.act import ACTTransformer
from udit.normalizer import Normalizer
from udit.registry import Knob
from udit.samplers import TIMESTEP_SPACINGS
from udit.shapes import is_image, lowdim_dims

Generators = torch.Generator | list[torch.Generator] | None

# torch.compile'd noise networks, keyed by the network itself rather than stored on the policy: the
# EMA callback deep-copies the policy, and a copied compiled wrapper would still call the original
# network (the trained weights, not the averaged ones). Keyed so, every copy compiles its own.
_COMPILED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def gaussian(shape: tuple[int, ...], device: torch.device, generator: Generators) -> Tensor:
    """Standard normal noise of ``shape``; with a list of generators row i comes from generator i, so
    each row is the noise it would be in a batch of its own (diffusers' schedulers do the same)."""
    if isinstance(generator, list):
        return torch.cat([torch.randn((1, *shape[1:]), device=device, generator=g) for g in generator])
    return torch.randn(shape, device=device, generator=generator)


def knobs(init: Any, args: dict[str, Any], names: dict[str, str]) -> dict[str, Knob]:
    """Shared knobs ``{component parameter: Knob}`` from ``init``'s arguments ``{component parameter: argument}``,
    each with the value in ``args``, the default ``init`` declares, and the argument that sets it."""
    params = inspect.signature(init).parameters
    return {key: Knob(args[arg], params[arg].default, arg) for key, arg in names.items()}


# The contract arguments every component of a kind takes (README: "how to add a component").
ENCODER_CONTRACT = {"obs_shapes"}
# How far outside its training range (normalised to [-1, 1]) an observation may be before acting on it
# is refused: 100 is 50 training ranges away, far past any real drift, short of an overflow.
OBS_LIMIT = 100.0
# ...where a dimension's range counts as at least this fraction of its key's widest: demonstrations
# that never moved a dimension say little about how far it can go. Scripted Lift never tilts the cube:
# the tilt's half-range is 0.006 where its key's widest (the cube's turn about the vertical) is 1, so a
# cube knocked onto its side sat 113 half-ranges out and was refused; against a tenth of 1 it is 7.
OBS_RANGE_FLOOR = 0.1
# The check's rule, kept with every cached evaluation (udit.study.report). Raise it with any change: a
# change that only refuses less (as 2 did) leaves stale just the evaluations that ended episodes refused.
OBS_CHECK_VERSION = 2
BACKBONE_CONTRACT = {"action_dim", "horizon", "cond_dim", "n_obs_steps"}
# What a policy does with an action value outside its training data's range (Policy.env_actions).
OUT_OF_RANGE = ("clip", "report")
# How a trained policy computes its chunks (Policy.set_acting).
ACTING = ("frozen", "eager")


class Policy(L.LightningModule, abc.ABC):
    """Shared by every policy; subclasses implement ``loss`` and ``normalized_chunk``.

    Args:
        obs_encoder, obs_feature_dim, obs_encoder_kwargs: registered observation encoder, its feature
            size, and its own options (e.g. ``{crop: 76, weights: path/to/resnet18.pt}`` for cameras).
        horizon, n_obs_steps, n_action_steps: the chunk geometry (:mod:`udit.chunking`).
        lr, weight_decay, betas, warmup_steps: AdamW with a cosine schedule after a linear warm-up.
        action_dim, obs_shapes, env_args, action_space, control_hz: filled in from the dataset by the CLI
            (``action_dim``: the data's action width, any; ``action_space`` says how predicted actions
            become env actions, :mod:`udit.actions`; ``control_hz``: the rate the data was recorded at,
            its env_args' ``control_freq`` or ``--data.control_hz``, None when unknown).
    """

    # Whether a chunk is drawn from noise (a generator changes it): several samples of one observation
    # then differ, and the sampled-action error keeps the nearest of them (udit.training.metrics).
    samples_noise: bool = True
    # Set by set_out_of_range, not an argument: how a trained policy is run, as its sampling is.
    out_of_range: str = "clip"
    out_of_range_values: int = 0
    last_out_of_range: int = 0
    # Set by set_acting, as out_of_range is.
    acting: str = "eager"
    acting_asked: str = "eager"
    acting_note: str | None = None
    _frozen: frozen.FrozenFunction | None = None

    def __init__(
        self,
        obs_encoder: registry.choice("obs_encoder") = "mlp",
        obs_feature_dim: int = 64,
        obs_encoder_kwargs: dict[str, Any] | None = None,
        horizon: int = 16,
        n_obs_steps: int = 2,
        n_action_steps: int = 8,
        lr: float = 1e-3,
        weight_decay: float = 1e-6,
        betas: tuple[float, float] = (0.95, 0.999),
        warmup_steps: int = 200,
        action_dim: int = 7,
        obs_shapes: dict[str, list[int]] | None = None,
        env_args: dict[str, Any] | None = None,
        action_space: actions_lib.ActionSpace = "delta",
        control_hz: float | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()  # collects the subclass's own arguments too
        self.check_arguments(dict(self.hparams))
        self.geometry = ChunkGeometry(horizon, n_obs_steps, n_action_steps)
        obs_shapes = obs_shapes or {}
        self.normalizer = Normalizer({"action": action_dim, **lowdim_dims(obs_shapes)})  # images: their encoder
        self.obs_encoder = registry.build_with("obs_encoder", obs_encoder, {"obs_shapes": obs_shapes},
                                               self.encoder_knobs(self.hparams), obs_encoder_kwargs or {})
        self.reset()

    @classmethod
    def check_arguments(cls, args: dict[str, Any]) -> None:
        """Refuse arguments that would not take effect. The CLI calls it on the parsed config, before
        it reads or collects any data; ``args`` holds every constructor argument."""
        ChunkGeometry(args["horizon"], args["n_obs_steps"], args["n_action_steps"])
        # AdamW's and the schedule's values, refused here rather than by torch at the first step.
        lr, decay, betas, warmup = args["lr"], args["weight_decay"], list(args["betas"]), args["warmup_steps"]
        if not (math.isfinite(lr) and lr > 0):
            raise ArgumentError(f"`lr`={lr}: must be a number > 0")
        if not (math.isfinite(decay) and decay >= 0):
            raise ArgumentError(f"`weight_decay`={decay}: must be a number >= 0")
        if len(betas) != 2 or not all(0 <= b < 1 for b in betas):
            raise ArgumentError(f"`betas`={betas}: must be two numbers in [0, 1)")
        if warmup < 0:
            raise ArgumentError(f"`warmup_steps`={warmup}: must be at least 0")
        hz = args.get("control_hz")
        if hz is not None and not (math.isfinite(hz) and hz > 0):
            raise ArgumentError(f"`control_hz`={hz}: must be a number of control steps per second > 0, or null")
        if args["obs_feature_dim"] < 1:
            raise ArgumentError(f"`obs_feature_dim`={args['obs_feature_dim']}: must be at least 1")
        registry.check_with("obs_encoder", args["obs_encoder"], ENCODER_CONTRACT, cls.encoder_knobs(args),
                            args["obs_encoder_kwargs"] or {}, own_argument="obs_encoder_kwargs")

    @staticmethod
    def encoder_knobs(args: dict[str, Any]) -> dict[str, Knob]:
        return knobs(Policy.__init__, args, {"feature_dim": "obs_feature_dim"})

    # ---- what a policy defines ------------------------------------------------------------------

    @abc.abstractmethod
    def loss(self, batch: dict[str, Any], generator: torch.Generator | None = None) -> Tensor:
        """Training objective on one batch of raw observations and actions."""

    @abc.abstractmethod
    def normalized_chunk(self, cond: Tensor, generator: Generators = None) -> Tensor:
        """Encoder features [B, To, D] -> a normalised action chunk [B, horizon, action_dim]."""

    # ---- training -------------------------------------------------------------------------------

    def setup(self, stage: str) -> None:
        datamodule = getattr(self.trainer, "datamodule", None)
        if stage == "fit" and datamodule is not None:
            if datamodule.action_dim != self.hparams.action_dim:
                raise UditError(f"{datamodule.path}: actions have width {datamodule.action_dim}, "
                                f"the model expects {self.hparams.action_dim}")
            if not bool(self.normalizer.fitted):
                self.normalizer.fit(datamodule.stats())

    @property
    def camera_keys(self) -> list[str]:
        """The camera images among the observations the policy acts on (``agentview_image``, ...)."""
        return [k for k in self.obs_encoder.keys if is_image(self.hparams.obs_shapes[k])]

    def condition(self, obs: dict[str, Tensor]) -> Tensor:
        """Raw observations [B, To, ...] -> encoder features [B, To, D] (low-dim keys normalised here)."""
        missing = [k for k in self.obs_encoder.keys if k not in obs]
        if missing:
            raise UditError(f"observation is missing key(s) {missing}; the policy uses {self.obs_encoder.keys}")
        To = self.geometry.n_obs_steps
        ranges = self.normalizer.ranges
        return self.obs_encoder({
            k: self.normalizer.normalize(k, obs[k][:, :To].float()) if k in ranges else obs[k][:, :To]
            for k in self.obs_encoder.keys
        })

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        loss = self.loss(batch)
        finite = everywhere = bool(torch.isfinite(loss))
        if self._trainer is not None:
            # Every DDP rank stops at the same step, or the others would wait in the gradients' all-reduce
            # for a peer that left (a hang under NCCL until its timeout, a collective's traceback under gloo).
            everywhere = self._trainer.strategy.reduce_boolean_decision(finite, all=True)
        if not everywhere:
            what = loss.item() if not finite else "not finite on another process"
            raise ArgumentError(f"the training loss is {what} at step {self.global_step}: training stopped "
                            "before a non-finite model was saved (check the data, or lower `lr`)")
        self.log("train/loss", loss, prog_bar=True, batch_size=len(batch["action"]))
        self.log("train/lr", self.optimizers().param_groups[0]["lr"], batch_size=len(batch["action"]))
        return loss

    def validation_step(self, batch: dict[str, Any], batch_idx: int, stage: str = "val") -> Tensor:
        # Fixed noise per batch, so validation losses compare across epochs.
        generator = torch.Generator(device=self.device).manual_seed(batch_idx)
        loss = self.loss(batch, generator)
        self.log(f"{stage}/loss", loss, prog_bar=True, sync_dist=True, batch_size=len(batch["action"]))
        return loss

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        return self.validation_step(batch, batch_idx, stage="test")

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if grads:
            norm = torch.nn.utils.get_total_norm(grads)
            # fp16's loss scaler expects the odd inf gradient and skips that step itself.
            if not torch.isfinite(norm) and "16-mixed" != str(self.trainer.precision):
                raise ArgumentError(f"the gradient norm is {norm.item()} at step {self.global_step}: training stopped "
                                "before a non-finite model was saved (check the data, or lower `lr`)")
            self.log("train/grad_norm", norm)

    def param_groups(self) -> list[dict[str, Any]]:
        """AdamW parameter groups; a network with ``optim_groups(weight_decay)`` picks its own decay."""
        groups, rest = [], []
        for child in self.children():
            if hasattr(child, "optim_groups"):
                groups += child.optim_groups(self.hparams.weight_decay)
            else:
                rest += list(child.parameters())
        return [g for g in [*groups, {"params": rest}] if g["params"]]

    def configure_optimizers(self) -> dict[str, Any]:
        hp = self.hparams
        optimizer = torch.optim.AdamW(self.param_groups(), lr=hp.lr, betas=tuple(hp.betas),
                                      weight_decay=hp.weight_decay)
        schedule = get_cosine_schedule_with_warmup(optimizer, hp.warmup_steps, self.trainer.estimated_stepping_batches)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": schedule, "interval": "step"}}

    @classmethod
    def rebuild(cls, hparams: dict[str, Any], state: dict[str, Tensor]) -> Policy:
        """The policy saved as ``hparams`` and ``state`` (a checkpoint, or a copy for a worker process);
        the ``_class_path``-style keys LightningCLI adds to the hyperparameters are not arguments."""
        args = {k: v for k, v in hparams.items() if not k.startswith("_")}
        encoder = args.get("obs_encoder_kwargs") or {}
        if encoder.get("weights"):
            # A pretrained trunk's file only seeded training: the state dict replaces every weight, and
            # the file need not exist where the policy is loaded.
            args["obs_encoder_kwargs"] = {**encoder, "weights": None}
        policy = cls(**args)
        policy.load_state_dict(state)
        return policy

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # load_policy reads it to rebuild the right class from a checkpoint alone.
        checkpoint["policy_class"] = f"{type(self).__module__}.{type(self).__qualname__}"

    # ---- predicting -----------------------------------------------------------------------------

    @torch.inference_mode()
    def env_chunk(self, obs: dict[str, Tensor], generator: Generators = None) -> Tensor:
        """Raw observations [B, To, ...] -> the whole predicted chunk [B, horizon, action_dim], unnormalised
        (in env units, still in the policy's action space: ``absolute_6d`` keeps its 6-D rotation)."""
        if not bool(self.normalizer.fitted):
            raise UditError("the policy's normaliser was never fitted: train it (udit fit) before acting")
        obs = {k: v.to(self.device) for k, v in obs.items()}
        self.check_observations(obs)
        if self._frozen is not None:
            chunk = self._frozen(*self.chunk_inputs(obs, generator)).to(self.device)
        else:
            chunk = self.normalized_chunk(self.condition(obs), generator)
        return self.normalizer.unnormalize("action", chunk)

    def check_observations(self, obs: dict[str, Tensor]) -> None:
        """Refuse a low-dim observation far outside what the policy was trained on: normalised, the
        training data spans [-1, 1], and a value beyond ``OBS_LIMIT`` (50 training ranges away: a
        unit error, a broken sensor, 1e30) would overflow the network into arbitrary or NaN actions.
        A dimension's range counts as at least ``OBS_RANGE_FLOOR`` of its key's widest."""
        refused: dict[int, str] = {}
        for key in self.obs_encoder.keys:
            if key in self.normalizer.ranges and key in obs:
                x = obs[key].float()
                r = self.normalizer.ranges[key]
                # 1 / scale is a dimension's half-range (1 for a constant or a rotation's): the floor
                # widens only one narrower than a tenth of the key's widest. A checkpoint older than
                # low/high has them rebuilt as +-1 about a constant (normalizer._Range), which can
                # widen that key's floor: such a check is laxer, never stricter.
                leeway = (OBS_RANGE_FLOOR * (r.high - r.low).amax() / 2 * r.scale).clamp_min(1.0)  # no host sync
                distance = self.normalizer.normalize(key, x).abs() / leeway
                worst = distance.reshape(len(x), -1).amax(1)  # per row
                for row in torch.nonzero(~(worst <= OBS_LIMIT)).flatten().tolist():  # NaN is refused too
                    refused.setdefault(row, f"observation {key!r} is far outside the range the policy was trained "
                                            f"on ({float(worst[row]):.3g} half-ranges from the middle of its training "
                                            f"data, a half-range counted as at least {OBS_RANGE_FLOOR:g} of the key's "
                                            f"widest; beyond {OBS_LIMIT:g} is refused): no action is computed from it")
        if refused:
            raise ObservationOutOfRange(dict(sorted(refused.items())))

    @torch.inference_mode()
    def predict_action(self, obs: dict[str, Tensor], generator: Generators = None) -> Tensor:
        """Raw observations [B, To, ...] -> the env actions to execute [B, n_action_steps, env width] (env
        units: the data's action width; ``absolute_6d`` chunks are 10 wide and come back as the controller's
        7, :func:`udit.actions.env_action_dim`). ``generator`` may be
        a list, one per row: row i's noise is then what it would be in a batch of its own."""
        return self.env_actions(self.env_chunk(obs, generator)[:, self.geometry.executed])

    # ---- frozen acting (udit.frozen): where the weights no longer change ----------------------------

    def set_acting(self, mode: str) -> Policy:
        """``frozen``: every chunk from one graph of fixed weights run by ONNX Runtime (``udit eval``,
        ``udit serve`` and the grid's scoring, where the weights do not change); where this policy
        cannot be frozen, it acts eagerly and :attr:`acting_note` says why. ``eager``: PyTorch, op by
        op, as in training's rollouts of the live EMA weights. :meth:`acting_line` says which."""
        if mode not in ACTING:
            raise UditError(f"--acting {mode!r}: expected one of {', '.join(ACTING)}")
        self.acting_asked, self._frozen, self.acting, self.acting_note = mode, None, "eager", None
        if mode == "frozen":
            self.acting_note = frozen.unavailable() or self.cannot_freeze()
            if self.acting_note is None:
                self._frozen, self.acting = frozen.FrozenFunction(self, self.chunk_from), "frozen"
        return self

    def prepare_acting(self, batch: int = 1) -> None:
        """Trace the frozen graph for ``batch`` observations now rather than at the first chunk."""
        if self._frozen is None:
            return
        self._frozen.prepare(*self.chunk_inputs(self.zero_window(batch), torch.Generator().manual_seed(0)))

    def zero_window(self, batch: int = 1) -> dict[str, Tensor]:
        """An all-zero observation window [batch, n_obs_steps, ...] of every key, in each key's dtype."""
        To = self.geometry.n_obs_steps
        return {k: torch.zeros(batch, To, *s, dtype=torch.uint8 if is_image(s) else torch.float32)
                for k, s in (self.hparams.obs_shapes or {}).items()}

    def acting_line(self) -> str:
        """The line ``udit eval`` and ``udit serve`` print of how the policy acts."""
        if self.acting == "frozen":
            return "acting: frozen (one ONNX Runtime graph per chunk)"
        why = f": frozen acting does not apply, {self.acting_note}" if self.acting_note else ""
        return f"acting: eager (PyTorch){why}"

    def cannot_freeze(self) -> str | None:
        """Why this policy's chunks cannot be one frozen graph, or None."""
        if self.device.type != "cpu":
            return f"ONNX Runtime runs udit's graphs on the CPU, and this policy is on {self.device}"
        return None

    def chunk_inputs(self, obs: dict[str, Tensor], generator: Generators) -> list[Tensor]:
        """What the frozen graph takes for one chunk: the observations [B, To, ...] in encoder order,
        the normalised keys in float32 as :meth:`condition` makes them (a simulator's float64 state
        would otherwise be a second graph, traced at an episode's first step, after the warm-up's)."""
        ranges = self.normalizer.ranges
        return [obs[k].float() if k in ranges else obs[k] for k in self.obs_encoder.keys]

    def chunk_from(self, *inputs: Tensor) -> Tensor:
        """The normalised chunk of :meth:`chunk_inputs`' tensors: the function the frozen graph traces."""
        return self.normalized_chunk(self.condition(dict(zip(self.obs_encoder.keys, inputs, strict=True))))

    def set_out_of_range(self, mode: str) -> Policy:
        """``clip`` (the default) or ``report`` the action values outside the training data's range
        (``udit eval`` / ``udit serve --out_of_range``); see :meth:`in_range`."""
        if mode not in OUT_OF_RANGE:
            raise UditError(f"--out_of_range {mode!r}: expected one of {', '.join(OUT_OF_RANGE)}")
        self.out_of_range = mode
        return self

    def env_actions(self, chunk: Tensor) -> Tensor:
        """Actions in the policy's space (env units) -> the env actions to send: :meth:`in_range`, then
        :func:`udit.actions.to_env`. Every chunk a policy hands out passes here."""
        return actions_lib.to_env(self.in_range(chunk), self.hparams.action_space)

    def in_range(self, chunk: Tensor) -> Tensor:
        """``chunk`` (the policy's action space, env units) within the range of the training data's actions.

        A value outside it (the normaliser's ``low``/``high``) is clipped to it, or with
        ``out_of_range`` ``report`` left as it is; either way :attr:`last_out_of_range` counts such
        values in this chunk and :attr:`out_of_range_values` since the policy was loaded. The range
        applies in the policy's action space, before ``to_env``: for ``delta`` and ``absolute``
        actions that is the env's space itself (of the data's width); ``absolute_6d`` clips its 6-D rotation column by
        column before it becomes a rotation vector, since a box of rotation vectors is no set of
        rotations (r and r - 2 pi r/|r| are the same one). NaN and inf are left for ``to_env`` to refuse:
        clipped, an overflow would pass for an action."""
        low, high = (b.to(chunk.device) for b in self.normalizer.bounds("action"))
        n = int(((chunk < low) | (chunk > high)).sum())
        self.last_out_of_range = n
        self.out_of_range_values += n
        if n and self.out_of_range == "clip":
            return torch.where(torch.isfinite(chunk), torch.clamp(chunk, low, high), chunk)
        return chunk

    # ---- acting: the agent contract (reset, act) that udit.sim's episode loop drives ---------------

    def reset(self, env: Any = None, seed: int | None = None) -> None:
        """Start an episode: forget the observation history and queued actions; ``seed`` fixes the
        sampling noise of the whole episode. ``env`` is unused: a learned policy sees observations only."""
        self.reset_envs([seed])

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """One environment's observation (per-step arrays, env units) -> the env action to take now
        [env width] (:meth:`predict_action`)."""
        return self.act_envs([obs])[0]

    def reset_envs(self, seeds: list[int | None]) -> None:
        """Start an episode in each of ``len(seeds)`` environments that step in lockstep (a vectorised
        evaluation); each seed fixes its own episode's sampling noise, whatever the others are."""
        self._history = [collections.deque(maxlen=self.geometry.n_obs_steps) for _ in seeds]
        self._queue: collections.deque = collections.deque()
        device = self.device
        self._generators = None if None in seeds else [torch.Generator(device=device).manual_seed(s) for s in seeds]

    def act_envs(self, observations: list[dict[str, np.ndarray]]) -> np.ndarray:
        """Each environment's observation -> the env action each takes now [N, env width], in one policy call.

        Predicts a chunk for all environments when the queue of ``n_action_steps`` actions runs out
        (receding horizon). The first observation of an episode fills the whole observation window.
        """
        # Each step's observations are checked before any enters a window: a refused row leaves every
        # history as it was, so an episode loop can end that episode and step the others again.
        self.check_observations({k: torch.from_numpy(np.stack([np.asarray(o[k]) for o in observations])).to(self.device)
                                 for k in self.obs_encoder.keys
                                 if k in self.normalizer.ranges and all(k in o for o in observations)})
        for history, obs in zip(self._history, observations, strict=True):
            history.extend([obs] * (history.maxlen if not history else 1))
        if not self._queue:
            window = {k: torch.from_numpy(np.stack([np.stack([o[k] for o in h]) for h in self._history]))
                      for k in self.obs_encoder.keys}  # [N, To, ...]
            chunk = self.predict_action(window, self._generators).cpu().numpy()  # [N, n_action_steps, width]
            self._queue.extend(chunk.swapaxes(0, 1))
        return self._queue.popleft()

    def uses_next_observation(self) -> bool:
        """Whether the observation that follows the action ``act`` just returned will be in the window
        of a later prediction. Only the last ``n_obs_steps`` before each chunk is predicted are, so an
        episode loop need not render the cameras for the others. A subclass that acts its own way
        (another ``act_envs``) sees every one."""
        if type(self).act_envs is not Policy.act_envs or type(self).act is not Policy.act:
            return True
        return len(self._queue) < self.geometry.n_obs_steps

    # ---- cost -----------------------------------------------------------------------------------

    def parameter_counts(self) -> dict[str, int]:
        """Parameters of each component that has any (``obs_encoder``, ``noise_net``, ...), and the total."""
        counts = {name: sum(p.numel() for p in module.parameters()) for name, module in self.named_children()}
        return {**{k: v for k, v in counts.items() if v}, "total": sum(p.numel() for p in self.parameters())}

    def inference_flops(self) -> dict[str, int]:
        """Forward FLOPs (a multiply-add is 2) at batch 1 of one sampled action chunk, encoder included."""
        from torch.utils.flop_counter import FlopCounterMode

        obs = {k: torch.zeros(1, self.geometry.n_obs_steps, *s) for k, s in (self.hparams.obs_shapes or {}).items()}
        was_training = self.training
        self.eval()
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            self.normalized_chunk(self.obs_encoder(obs))
        self.train(was_training)
        return {"per_chunk": counter.get_total_flops()}


class DiffusionPolicy(Policy):
    """A diffusion policy over action chunks, conditioned on ``n_obs_steps`` observations.

    Args:
        backbone, block, mask, decoder: registered components of the noise network.
        backbone_kwargs: the backbone's own options, e.g. ``{kernel_size: 5, step_dim: 256}`` for ``unet``.
        width, depth, head_dim, mlp_ratio, dropout: the backbone's size (depth: blocks per stage).
            These and block, mask and decoder are shared knobs: a backbone that does not take one
            refuses it unless it is left at its default here.
        objective: what the network learns to predict: ``epsilon`` (DDPM's noise) or ``flow`` (the
            velocity of rectified flow, for few-step sampling).
        num_train_timesteps, beta_schedule: the training noise schedule (flow: the step range the
            network sees, and no beta schedule).
        sampler, num_inference_steps: a registered sampler of the objective (epsilon: ``ddpm``,
            ``ddim``, ``dpmsolver++``, ``unipc``; flow: ``euler``), and its number of steps;
            :meth:`set_sampling` changes them on a trained policy.
        timestep_spacing: which training steps an epsilon sampler visits (``leading``, ``linspace``,
            ``trailing``; None: the sampler's own), :mod:`udit.samplers`.
        compile: run the noise network through ``torch.compile`` in training and acting (on CUDA in
            ``reduce-overhead`` mode: CUDA graphs); the weights and checkpoints are the same.
        **kwargs: the arguments every policy shares (:class:`Policy`).
    """

    def __init__(
        self,
        backbone: registry.choice("backbone") = "udit",
        block: registry.choice("block") = "adaln",
        mask: registry.choice("mask") = "bidirectional",
        decoder: registry.choice("decoder") = "asymmetric",
        backbone_kwargs: dict[str, Any] | None = None,
        width: int = 64,
        depth: list[int] = [1, 1, 1],  # noqa: B006 - jsonargparse needs the literal default
        head_dim: int = 32,
        mlp_ratio: float = 4.0,
        dropout: float = 0.0,
        objective: registry.choice("objective") = "epsilon",
        num_train_timesteps: int = 100,
        beta_schedule: Literal["linear", "scaled_linear", "squaredcos_cap_v2"] = "squaredcos_cap_v2",
        sampler: registry.choice("scheduler") = "ddim",
        num_inference_steps: int = 10,
        timestep_spacing: Literal["leading", "linspace", "trailing"] | None = None,
        compile: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        hp = self.hparams
        given = dict(action_dim=hp.action_dim, horizon=hp.horizon, cond_dim=self.obs_encoder.output_dim,
                     n_obs_steps=hp.n_obs_steps)
        self.noise_net = registry.build_with("backbone", backbone, given, self.backbone_knobs(hp),
                                             backbone_kwargs or {})
        self.objective = registry.build_with("objective", objective, {}, self.schedule_knobs(hp), {})
        self.sampler = registry.build_with("scheduler", sampler, {}, self.sampler_knobs(hp), {})

    @classmethod
    def check_arguments(cls, args: dict[str, Any]) -> None:
        super().check_arguments(args)
        for key in ("width", "head_dim", "num_train_timesteps"):
            if args[key] < 1:
                raise ArgumentError(f"`{key}`={args[key]}: must be at least 1")
        if not args["mlp_ratio"] > 0:
            raise ArgumentError(f"`mlp_ratio`={args['mlp_ratio']}: must be a number > 0")
        if not args["depth"] or min(args["depth"]) < 1:
            raise ArgumentError(f"`depth`={list(args['depth'])}: must list at least one stage of at least 1 block")
        registry.check_with("backbone", args["backbone"], BACKBONE_CONTRACT, cls.backbone_knobs(args),
                            args["backbone_kwargs"] or {}, own_argument="backbone_kwargs")
        registry.check_with("objective", args["objective"], set(), cls.schedule_knobs(args), {},
                            own_argument="objective")
        cls.check_sampling(args)

    @classmethod
    def check_sampling(cls, args: dict[str, Any]) -> None:
        """Refuse a sampler that does not invert the objective, or a step count it cannot take."""
        sampler, objective = args["sampler"], args["objective"]
        serves = getattr(registry.get("scheduler", sampler), "objective", "epsilon")
        if serves != objective:
            fitting = [n for n in registry.names("scheduler")
                       if getattr(registry.get("scheduler", n), "objective", "epsilon") == objective]
            raise ArgumentError(f"`sampler`={sampler} does not apply to `objective`={objective}: it samples "
                            f"{serves} networks; choose one of {', '.join(fitting)}")
        spacing = args.get("timestep_spacing")
        if spacing is not None and spacing not in TIMESTEP_SPACINGS:
            raise ArgumentError(f"`timestep_spacing`={spacing!r}: expected one of {', '.join(TIMESTEP_SPACINGS)}")
        registry.check_with("scheduler", sampler, set(), cls.sampler_knobs(args), {}, own_argument="sampler")
        steps, most = args["num_inference_steps"], args["num_train_timesteps"]
        if objective == "epsilon" and not 1 <= steps <= most:
            raise ArgumentError(f"`num_inference_steps`={steps}: must be in 1..num_train_timesteps ({most})")
        if steps < 1:
            raise ArgumentError(f"`num_inference_steps`={steps}: must be at least 1")

    @staticmethod
    def schedule_knobs(args: dict[str, Any]) -> dict[str, Knob]:
        """The schedule's knobs, shared by objectives and samplers; flow has no beta schedule."""
        names = ("num_train_timesteps", "beta_schedule")
        return knobs(DiffusionPolicy.__init__, args, {k: k for k in names})

    @staticmethod
    def sampler_knobs(args: dict[str, Any]) -> dict[str, Knob]:
        """A sampler's knobs: the schedule's, and the epsilon samplers' timestep spacing."""
        spacing = {"timestep_spacing": "timestep_spacing"}
        return {**DiffusionPolicy.schedule_knobs(args),
                **knobs(DiffusionPolicy.__init__, {"timestep_spacing": None, **args}, spacing)}

    def set_sampling(self, sampler: str | None = None, num_inference_steps: int | None = None,
                     timestep_spacing: str | None = None) -> DiffusionPolicy:
        """Sample this trained policy with another sampler of its objective, number of steps or
        timestep spacing (``udit eval --sampler --num_inference_steps --timestep_spacing``; None keeps
        the policy's); its hyperparameters record the change, so worker processes rebuilt from them
        sample the same way."""
        args = {"timestep_spacing": None, **self.hparams}
        changes = {"sampler": sampler, "num_inference_steps": num_inference_steps, "timestep_spacing": timestep_spacing}
        args.update({k: v for k, v in changes.items() if v is not None})
        self.check_sampling(args)
        self.sampler = registry.build_with("scheduler", args["sampler"], {}, self.sampler_knobs(args), {})
        for key in changes:
            self.hparams[key] = args[key]
        # A frozen graph holds the old sampler's steps; and whether the new one can be frozen is its own.
        # Nothing changed (udit serve reading the sampling back), nothing is traced again.
        return self.set_acting(self.acting_asked) if any(v is not None for v in changes.values()) else self

    @staticmethod
    def backbone_knobs(args: dict[str, Any]) -> dict[str, Knob]:
        """The knobs shared by backbones; one a backbone does not take must stay at its default."""
        names = ("width", "depth", "head_dim", "mlp_ratio", "dropout", "block", "mask", "decoder")
        return knobs(DiffusionPolicy.__init__, {**args, "depth": list(args["depth"])}, {k: k for k in names})

    def loss(self, batch: dict[str, Any], generator: torch.Generator | None = None) -> Tensor:
        """The objective's MSE on one batch (epsilon: the noise; flow: the velocity)."""
        action = self.normalizer.normalize("action", batch["action"])
        cond = self.condition(batch["obs"])
        corrupted = self.objective.corrupt(action, generator)
        return F.mse_loss(self.network()(corrupted.sample, corrupted.timestep, cond), corrupted.target)

    def network(self) -> Any:
        """The noise network to call: itself, or its compiled form under ``compile``."""
        if not self.hparams.get("compile", False):
            return self.noise_net
        if self.noise_net not in _COMPILED:
            mode = "reduce-overhead" if self.device.type == "cuda" else None
            _COMPILED[self.noise_net] = torch.compile(self.noise_net, mode=mode)
        return _COMPILED[self.noise_net]

    @torch.inference_mode()
    def normalized_chunk(self, cond: Tensor, generator: Generators = None) -> Tensor:
        """Sample a whole chunk [B, horizon, Da] (normalised units) from Gaussian noise."""
        return self.denoise(self.noise(len(cond), cond.device, generator), cond, generator)

    def noise(self, batch: int, device: torch.device, generator: Generators) -> Tensor:
        """The Gaussian noise [B, horizon, Da] a chunk is sampled from."""
        return gaussian((batch, self.hparams.horizon, self.hparams.action_dim), device, generator)

    def denoise(self, x: Tensor, cond: Tensor, generator: Generators = None) -> Tensor:
        """The sampler's steps from the noise ``x`` [B, horizon, Da] to the chunk, given encoder features."""
        self.sampler.set_timesteps(self.hparams.num_inference_steps)
        steps = self.sampler.timesteps
        conditions = self.step_conditions(steps.to(cond.device), cond)
        network = self.noise_net if torch.onnx.is_in_onnx_export() else self.network()
        for t, conditioning in zip(steps, conditions, strict=True):
            t_batch = t.to(cond.device).expand(len(cond))
            prediction = network(x, t_batch, cond) if conditioning is None else network(x, t_batch, cond, conditioning)
            x = self.sampler.step(prediction, t, x, generator=generator).prev_sample
        return x

    def cannot_freeze(self) -> str | None:
        if not getattr(registry.get("scheduler", self.hparams.sampler), "deterministic", False):
            return (f"the {self.hparams.sampler} sampler draws fresh noise at every step (a deterministic one, "
                    "e.g. --sampler ddim, is frozen whole)")
        return super().cannot_freeze()

    def chunk_inputs(self, obs: dict[str, Tensor], generator: Generators) -> list[Tensor]:
        """The initial noise, drawn here from ``generator`` as eager sampling draws it, then the observations:
        a deterministic sampler draws nothing else, so the frozen chunk is the eager one."""
        first = obs[self.obs_encoder.keys[0]]
        return [self.noise(len(first), first.device, generator), *super().chunk_inputs(obs, generator)]

    def chunk_from(self, noise: Tensor, *obs: Tensor) -> Tensor:
        return self.denoise(noise, self.condition(dict(zip(self.obs_encoder.keys, obs, strict=True))))

    def step_conditions(self, steps: Tensor, cond: Tensor, max_rows: int = 256) -> list[Any]:
        """What the noise network takes from each sampling step and the observations, computed for
        many steps in one batch (``max_rows`` rows at a time, to bound the memory): at batch 1 the
        network is bound by per-call overhead, and this is about a third of its calls. ``None`` per
        step for a backbone without ``conditions`` (DP-U, DP-T), which computes it itself."""
        if not hasattr(self.noise_net, "conditions"):
            return [None] * len(steps)
        B, per_batch = len(cond), max(1, max_rows // len(cond))
        conditions = []
        for group in steps.split(per_batch):
            K = len(group)
            batched = self.noise_net.conditions(group.repeat_interleave(B), cond.repeat(K, *[1] * (cond.dim() - 1)))
            conditions += [[c[i * B:(i + 1) * B] for c in batched] for i in range(K)]  # rows are step-major
        return conditions

    def inference_flops(self) -> dict[str, int]:
        """Also one noise prediction's FLOPs: a chunk costs ``num_inference_steps`` of them.

        Each sampling step adds the same FLOPs (one noise prediction and its step's condition), so
        the chunk is counted at one and at two steps and extended to ``num_inference_steps``:
        counting it whole runs the network K times, about a minute for the paper's 255.6M DP-U at
        DDPM's 100 steps on a 2-core CPU."""
        from torch.utils.flop_counter import FlopCounterMode

        hp = self.hparams
        steps = hp.num_inference_steps
        try:
            hp.num_inference_steps = 1
            one = super().inference_flops()["per_chunk"]
            hp.num_inference_steps = 2
            two = super().inference_flops()["per_chunk"]
        finally:
            hp.num_inference_steps = steps
        flops = {"per_chunk": one + (steps - 1) * (two - one)}
        cond = torch.zeros(1, hp.n_obs_steps, self.obs_encoder.output_dim)
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            self.noise_net(torch.zeros(1, hp.horizon, hp.action_dim), torch.zeros(1, dtype=torch.long), cond)
        return {**flops, "noise_net": counter.get_total_flops()}


class ACTPolicy(Policy):
    """ACT (Zhao et al.): an encoder-decoder transformer that regresses the chunk with an L1 loss.

    Observation features (one token per observation step, from the shared registered encoder) go
    through the encoder; ``horizon`` learned action queries read them through the decoder. As the
    paper ran it, there is no CVAE latent ("plan") token. ``temporal_ensemble`` (ACT's m, e.g. 0.01)
    predicts at every step and averages all chunks that cover the current step with weights
    ``exp(-m * i)``, i = 0 for the oldest; it needs ``n_action_steps`` 1. None executes
    ``n_action_steps`` of each chunk instead.

    Args:
        width, n_heads, ff_dim, enc_layers, dec_layers, dropout: the transformer (ACT: 512, 8, 3200,
            4, 7, 0.1; its released code used only the first decoder layer, so 1 is the default here).
        **kwargs: the arguments every policy shares (:class:`Policy`; ACT's paper: lr 1e-5, weight decay 1e-4).
    """

    samples_noise = False  # the chunk is a regression: one per observation

    def __init__(
        self,
        width: int = 256,
        n_heads: int = 8,
        ff_dim: int = 1024,
        enc_layers: int = 4,
        dec_layers: int = 1,
        dropout: float = 0.1,
        temporal_ensemble: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        hp = self.hparams
        self.transformer = ACTTransformer(hp.action_dim, hp.horizon, self.obs_encoder.output_dim, hp.n_obs_steps,
                                          width, n_heads, ff_dim, enc_layers, dec_layers, dropout)

    @classmethod
    def check_arguments(cls, args: dict[str, Any]) -> None:
        super().check_arguments(args)
        if args["temporal_ensemble"] is not None and args["n_action_steps"] != 1:
            raise ArgumentError(f"`n_action_steps`={args['n_action_steps']} does not apply with "
                            "`temporal_ensemble`, which predicts at every step: set `n_action_steps` 1")

    def loss(self, batch: dict[str, Any], generator: torch.Generator | None = None) -> Tensor:
        """L1 between the predicted and the demonstrated (normalised) chunk."""
        action = self.normalizer.normalize("action", batch["action"])
        return F.l1_loss(self.transformer(self.condition(batch["obs"])), action)

    def normalized_chunk(self, cond: Tensor, generator: Generators = None) -> Tensor:
        return self.transformer(cond)

    def reset_envs(self, seeds: list[int | None]) -> None:
        super().reset_envs(seeds)
        self._chunks: list[Tensor] = []  # temporal ensembling: the chunks that may still cover a step

    @torch.inference_mode()
    def predict_action(self, obs: dict[str, Tensor], generator: Generators = None) -> Tensor:
        """With ``temporal_ensemble``, the ensembled action for this step [B, 1, env width]; it remembers the
        chunk, so it is called once per step of an episode (``act`` does)."""
        m = self.hparams.temporal_ensemble
        if m is None:
            return super().predict_action(obs, generator)
        # The chunk predicted k steps ago covers this step at index k from its present step.
        self._chunks.append(self.in_range(self.env_chunk(obs)[:, self.geometry.now :]))
        self._chunks = self._chunks[-self._chunks[-1].shape[1] :]  # older chunks no longer cover this step
        covering = [(k, c) for k, c in enumerate(reversed(self._chunks)) if k < c.shape[1]]
        oldest_first = covering[::-1]
        weights = torch.exp(-m * torch.arange(len(oldest_first), dtype=torch.float32, device=self.device))
        stacked = torch.stack([c[:, k] for k, c in oldest_first])  # [n, B, Da]
        action = (weights[:, None, None] * stacked).sum(0) / weights.sum()
        return actions_lib.to_env(action[:, None], self.hparams.action_space)


def policy_classes() -> dict[str, type[Policy]]:
    """Every concrete Policy subclass this process defines (udit's and any a plugin imported), by its
    name and its import paths (``ACTPolicy``, ``udit.ACTPolicy``, ``udit.policy.ACTPolicy``)."""
    found, todo = {}, [Policy]
    while todo:
        cls = todo.pop()
        todo += cls.__subclasses__()
        if inspect.isabstract(cls):
            continue
        for name in (cls.__name__, f"{cls.__module__}.{cls.__name__}", f"udit.{cls.__name__}"):
            found.setdefault(name, cls)
    return found
