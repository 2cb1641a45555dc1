"""LightningCLI for udit: the policies and the datamodule, EMA, rollouts, checkpoints and run directories."""

from __future__ import annotations

import inspect
import re
import sys
import warnings
from pathlib import Path
from typing import Any, Literal

from lightning.pytorch.cli import LightningArgumentParser, LightningCLI, SaveConfigCallback
from lightning.pytorch.plugins.io import CheckpointIO
from lightning.pytorch.utilities.exceptions import MisconfigurationException, SIGTERMException
from lightning.pytorch.utilities.rank_zero import rank_zero_info

from udit import registry, shipped
from udit.errors import ArgumentError, UditError, flag_suggestion, flags_given
from udit.policy import DiffusionPolicy, Policy, policy_classes
from udit.training.callback import BestCheckpoints, RolloutCallback
from udit.training.datamodule import RobomimicDataModule
from udit.training.ema import EMA
from udit.training.metrics import SampledActionError
from udit.training.quiet import quiet
from udit.training.resume import check_resume
from udit.training.runs import AtomicCheckpointIO, Checkpoints, finish_wandb, resolve_run_dir, wandb_logger, wandb_mode

TRAINER_DEFAULTS = {
    "max_steps": 1000,
    "default_root_dir": "runs/udit_lift",
    "check_val_every_n_epoch": 10,
    "log_every_n_steps": 10,
    "num_sanity_val_steps": 0,
    "enable_model_summary": False,  # udit params prints the counts; a run's terminal is udit's lines and the bar
}
CHECKPOINT_DEFAULTS = {
    "checkpoint.filename": "epoch{epoch:04d}-step{step:06d}",
    "checkpoint.auto_insert_metric_name": False,
    "checkpoint.every_n_epochs": 5,
    "checkpoint.save_on_train_epoch_end": True,  # on schedule, whether or not validation ran
    "checkpoint.save_top_k": 1,
    "checkpoint.save_last": True,  # a copy, not a link: a link dangles while its target is replaced
    # One last.ckpt per run, overwritten: a versioned last-v1.ckpt after a resume would leave the
    # last.ckpt that --ckpt_path last reads behind.
    "checkpoint.enable_version_counter": False,
}
# Which registry kind each model flag chooses from, for one-line errors that list the choices.
MODEL_CHOICES = {"backbone": "backbone", "block": "block", "mask": "mask", "decoder": "decoder",
                 "obs_encoder": "obs_encoder", "objective": "objective", "sampler": "scheduler"}


class UditParser(LightningArgumentParser):
    """LightningCLI's parser, but a bad flag is reported in one line, without usage or traceback, and
    a flag is never taken for a longer one it abbreviates (``--trainer.max_step`` is an error)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str, ex: Exception | None = None) -> None:
        if not self.exit_on_error:
            super().error(message, ex)
        sys.stderr.write(f"udit: error: {_one_line(message)}{self.suggestion(message)}\n")
        raise SystemExit(2)

    def suggestion(self, message: str) -> str:
        return flag_suggestion(self, message)


# jsonargparse's restricted number types, as a user would say them.
RESTRICTED = {"PositiveInt": "a positive integer", "NonNegativeInt": "an integer >= 0", "PositiveFloat": "a number > 0",
              "NonNegativeFloat": "a number >= 0", "ClosedUnitInterval": "a number from 0 to 1"}


def _one_line(message: str) -> str:
    restricted = re.search(r'key "([\w.]+)":.*?Not of type (\w+):\s*(\S*)\s*does not conform', message, re.S)
    if restricted and restricted.group(2) in RESTRICTED:
        key, kind, value = restricted.groups()
        flag = f"--{key.replace('.init_args.', '.')}" + (f" {value}" if value else "")
        optional = " (or null)" if "NoneType" in message else ""
        return f"{flag}: expected {RESTRICTED[kind]}{optional}"
    # Flat (`model.block`) or, through the subclass union, nested under `Parser key "model"`.
    key = re.search(r'key "(?:\w+\.)?model\.(?:init_args\.)?(\w+)"', message)
    if key is None and 'key "model"' in message:
        key = re.search(r'Parser key "(\w+)":\s+Expected a typing.Literal', message)
    if key and key.group(1) in MODEL_CHOICES:
        kind = MODEL_CHOICES[key.group(1)]
        got = re.search(r"Got value: (\S+)", message)
        value = f" {got.group(1)!r}" if got else ""
        choices = ", ".join(registry.names(kind))
        return f"--model.{key.group(1)}:{value} is not a registered {kind}; choose from {choices}"
    at = message.find("typing.Literal[")
    if at >= 0:  # a fixed set of values (--wandb.mode, --data.action_space, --model.timestep_spacing)
        options = re.findall(r"typing\.Literal\[([^\]]*)\]", message)
        got = re.search(r"(?:Given|Got) value: (\S+)", message[at:])
        if options and got:
            optional = " (or null)" if re.search(r"typing\.Literal\[[^\]]*\], <class 'NoneType'>", message) else ""
            choices = dict.fromkeys(c for group in options for c in group.split(", "))  # once each, in order
            return f"--{_flag(message, at)}: {got.group(1)!r} is not one of {', '.join(choices)}{optional}"
    typed = re.search(r"Expected a <class '(\w+)'>\. Got value: (\S+)", message)
    if typed and typed.group(1) in PLAIN_TYPES:  # --model.width abc, --model.compile maybe
        return f"--{_flag(message, typed.start())}: expected {PLAIN_TYPES[typed.group(1)]}, got {typed.group(2)!r}"
    return " ".join(message.split())


PLAIN_TYPES = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string"}


def _flag(message: str, at: int) -> str:
    """The flag a jsonargparse message at ``at`` is about: the innermost key before it, under ``model.``
    when the subclass union nests it (``Parser key "model": ... Parser key "width"``)."""
    keys = re.findall(r'key "([\w.]+)"', message[:at])
    return f"model.{keys[-1]}" if keys[0] == "model" and len(keys) > 1 else keys[-1]


class SaveConfig(SaveConfigCallback):
    """config.yaml in the run directory, and the same resolved config (data, trainer, rollout, EMA,
    checkpoints and seed as well as the model) in the wandb run's config."""

    def setup(self, trainer: Any, pl_module: Any, stage: str) -> None:
        # validate / test read a checkpoint and train nothing: they have no run folder of their own,
        # and a config.yaml in --trainer.default_root_dir would sit beside the runs, in none of them.
        if stage == "fit":
            super().setup(trainer, pl_module, stage)

    def save_config(self, trainer: Any, pl_module: Any, stage: str) -> None:
        import yaml
        from lightning.pytorch.loggers import WandbLogger

        for logger in trainer.loggers:
            if isinstance(logger, WandbLogger):
                config = yaml.safe_load(self.parser.dump(self.config, skip_none=False))
                logger.log_hyperparams({k: v for k, v in config.items() if k != "config"})


class UditCLI(LightningCLI):
    """LightningCLI over the policies and RobomimicDataModule, with EMA, rollouts and run directories.

    The model is any :class:`~udit.policy.Policy`, DiffusionPolicy by default; ``--model ACTPolicy``
    switches class and keeps every argument the new class shares with the old one.
    """

    def __init__(self, args: list[str] | None = None, run: bool = True, instantiate: bool = True) -> None:
        # instantiate=False: parse and check only (udit grid checks each cell so, before running any).
        self._instantiate = instantiate
        quiet()
        args = expand_configs(sys.argv[1:] if args is None else list(args))
        refuse_dropped_model_args(args)
        self._args = args  # before_instantiate_classes tells the flags given from a base config's values
        with warnings.catch_warnings():
            # LightningCLI warns when given args while sys.argv has some: here they are the process's own.
            warnings.filterwarnings("ignore", message="LightningCLI's args parameter")
            try:
                super().__init__(
                    Policy, RobomimicDataModule, subclass_mode_model=True, parser_class=UditParser,
                    trainer_defaults=TRAINER_DEFAULTS, save_config_callback=SaveConfig,
                    save_config_kwargs={"overwrite": True},
                    seed_everything_default=0, auto_configure_optimizers=False, args=args, run=run,
                )
            except MisconfigurationException as e:  # Lightning's word for a bad value, at any point of the run
                raise UditError(self.name_flag(" ".join(str(e).split()))) from None
            except ArgumentError as e:  # a model argument: the command line set it with --model.<name>
                raise e.as_flags() from None
            except Exception as e:
                # jsonargparse reports a constructor's UditError inside its own ValueError: the UditError is the news.
                cause = _udit_cause(e) if isinstance(e, ValueError) else None
                if cause is not None:
                    raise (cause.as_flags() if isinstance(cause, ArgumentError) else cause) from None
                # A SIGTERM to every process of a job (SLURM) also kills the DataLoader workers, whose
                # death may surface first: it is the same stop, and last.ckpt was saved for it.
                if getattr(getattr(self, "trainer", None), "received_sigterm", False):
                    raise SIGTERMException from None
                raise

    def _parse_ckpt_path(self) -> None:
        """LightningCLI's (private) hook that replaces the model config with a checkpoint's saved
        hyperparameters: under fit that would silently undo a ``--model`` flag given beside
        ``--ckpt_path`` and resume with the old value. udit instead reads the file once, safely, in
        ``check_resume``, which refuses a resume whose arguments differ."""
        if self.config.get("subcommand") != "fit":
            super()._parse_ckpt_path()  # validate / test: the model is the checkpoint's

    def name_flag(self, message: str) -> str:
        """Lightning's message about a value, led by the flag that set it where one section has that key."""
        config = getattr(self, "config", None)
        names = re.findall(r"`(\w+)`|(\w+)=", message)
        if config is None or not names:
            return message
        key = next(a or b for a, b in names)
        sections = ("trainer", "checkpoint", "best_checkpoints", "rollout", "val_action", "ema", "data")
        values = {s: self.section(config, s)[key] for s in sections if key in (self.section(config, s) or {})}
        if len(values) > 1:  # --checkpoint.every_n_epochs or --rollout.every_n_epochs: the one holding the value
            values = {s: v for s, v in values.items()
                      if re.search(rf"(?<![\w.-]){re.escape(str(v))}(?!\w|\.\d)", message)}
        return f"--{next(iter(values))}.{key}: {message}" if len(values) == 1 else message

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        # A flat `model:` section (no class_path) configures the default class.
        parser.set_defaults({"model": {"class_path": f"{DiffusionPolicy.__module__}.{DiffusionPolicy.__name__}"}})
        parser.add_lightning_class_args(EMA, "ema")
        parser.add_lightning_class_args(RolloutCallback, "rollout")
        parser.add_lightning_class_args(SampledActionError, "val_action")
        # Best first: at an epoch's end the best-k save comes before last.ckpt, so last.ckpt records it.
        parser.add_lightning_class_args(BestCheckpoints, "best_checkpoints")
        parser.add_lightning_class_args(Checkpoints, "checkpoint")
        parser.set_defaults(CHECKPOINT_DEFAULTS)
        parser.add_argument("--wandb.mode", type=Literal["auto", "online", "offline", "disabled"], default="auto",
                            help="auto: online when logged in and reachable, else offline")
        parser.add_argument("--wandb.project", type=str, default="udit")
        parser.add_argument("--wandb.name", type=str | None, default=None)
        parser.add_argument("--wandb.group", type=str | None, default=None, help="e.g. the grid a run belongs to")
        parser.add_argument("--wandb.tags", type=list[str], default=[], help="e.g. a grid cell's axis=value pairs")
        for key in ("horizon", "n_obs_steps", "n_action_steps"):
            parser.link_arguments(f"model.init_args.{key}", f"data.{key}")
        parser.link_arguments("data.action_space", "model.init_args.action_space")
        for key in ("action_dim", "obs_shapes", "env_args", "control_hz"):
            parser.link_arguments(f"data.{key}", f"model.init_args.{key}", apply_on="instantiate")

    def before_instantiate_classes(self) -> None:
        # Refuse knobs that would not take effect now, before the datamodule reads or collects data.
        model = self.section(self.config, "model")
        policy_class = policy_classes()[model.class_path]
        policy_class.check_arguments(model.init_args.as_dict())
        rollout = self.section(self.config, "rollout")
        refuse_unused_filming(self._args, rollout.n_videos, rollout.n_episodes)
        video_size = rollout.video_size if rollout.n_videos else None
        RolloutCallback.check_arguments(rollout.n_workers, rollout.n_envs, video_size)
        val_action = self.section(self.config, "val_action")
        refuse_unused_sampling(self._args, val_action.every_n_validations, val_action.n_samples, policy_class)
        if self.subcommand != "fit":
            return
        config = self.config.fit
        # Values Lightning takes without a word (0 batches: a run that trains nothing) or fails on deep
        # inside the loop (a modulo by zero), refused before a run directory is made.
        if config.trainer.accumulate_grad_batches is not None and config.trainer.accumulate_grad_batches < 1:
            raise UditError(f"--trainer.accumulate_grad_batches={config.trainer.accumulate_grad_batches}: "
                            "must be at least 1")
        if config.trainer.limit_train_batches is not None and config.trainer.limit_train_batches <= 0:
            raise UditError(f"--trainer.limit_train_batches={config.trainer.limit_train_batches}: would train no "
                            "batch; give a fraction in (0, 1] or a number of batches")
        self.run_dir, config.ckpt_path = resolve_run_dir(Path(config.trainer.default_root_dir), config.ckpt_path)
        config.trainer.default_root_dir = str(self.run_dir)
        config.checkpoint.dirpath = str(self.run_dir / "checkpoints")

    def instantiate_classes(self) -> None:
        if self._instantiate:
            super().instantiate_classes()

    def fit(self, **kwargs: Any) -> None:
        # Close the wandb run however the fit ends (done, refused, a full disk, SIGTERM), so a later
        # fit in the same process (a notebook) starts its own: wandb hands an open run to the next
        # WandbLogger, which would log under the failed fit's name, group and tags.
        resumed = f"resuming {self.config.fit.ckpt_path}" if self.config.fit.ckpt_path else "a new run"
        rank_zero_info(f"run: {self.run_dir} ({resumed})")
        try:
            self.trainer.fit(**kwargs)
        finally:
            wandb_line = finish_wandb(self.trainer)
        if wandb_line:
            rank_zero_info(wandb_line)
        last = self.run_dir / "checkpoints" / "last.ckpt"
        rank_zero_info(f"run: {self.run_dir} ({last.name if last.is_file() else 'no checkpoint'} at step "
                       f"{self.trainer.global_step}; udit eval --ckpt_path {last} scores it)")

    def section(self, config: Any, key: str, default: Any = None) -> Any:
        """``config[key]`` of the running subcommand (LightningCLI's own helper for this is private)."""
        config = config[self.subcommand] if self.subcommand else config
        return config.get(key, default)

    def instantiate_trainer(self, **kwargs: Any) -> Any:
        if self.subcommand == "fit" and self.config.fit.ckpt_path:
            # Before the Trainer, its logger and config.yaml: a resume that cannot work changes nothing.
            check_resume(self.config.fit.ckpt_path, self.model, self.datamodule)
        if self.subcommand is not None:
            # The data is read and checked (NaN, masks, windows) before the Trainer prints its device
            # lines, so a bad file is the only line; the trainer's own setup then finds it loaded.
            self.datamodule.setup("fit")
        if (self.subcommand in ("fit", "validate", "test") and not self.datamodule.valid_demos
                and "--val_action.every_n_validations" in flags_given(self._args, ("--val_action.every_n_validations",))
                and self.section(self.config, "val_action").every_n_validations > 0):
            raise UditError(f"--val_action.every_n_validations samples actions for validation windows, and "
                            f"{self.datamodule.path} has no validation demos: give a file with "
                            f"mask/{self.datamodule.valid_filter}, or drop the flag")
        rollout = self.section(self.config_init, "rollout")
        if self.subcommand is not None and isinstance(rollout, RolloutCallback):
            if rollouts_off_without_simulator(rollout, self.datamodule, self._args):
                self.section(self.config, "rollout").n_episodes = 0  # so the run's config.yaml says so
        if self.subcommand == "fit" and isinstance(rollout, RolloutCallback):
            rollout.check_environment(self.datamodule.env_args, self.datamodule.path, self.model.camera_keys)
        config = self.section(self.config_init, "trainer", default={})
        plugins = config.get("plugins") or []
        plugins = list(plugins) if isinstance(plugins, list) else [plugins]
        if not any(isinstance(p, CheckpointIO) for p in plugins):
            plugins.append(AtomicCheckpointIO())
        kwargs["plugins"] = plugins
        if config.get("logger") in (None, True):
            if self.subcommand == "fit":
                wandb = self.section(self.config, "wandb")
                mode = wandb_mode(wandb.mode)
                kwargs["logger"] = wandb_logger(self.run_dir, wandb.project, wandb.name, mode, wandb.group, wandb.tags,
                                                resume=bool(self.config.fit.ckpt_path))
            else:
                kwargs["logger"] = False
        return super().instantiate_trainer(**kwargs)


def _udit_cause(e: BaseException | None) -> UditError | None:
    while e is not None and not isinstance(e, UditError):
        e = e.__cause__ or e.__context__
    return e


# What rollouts read from the command line: none of it can take effect without a simulator.
ROLLOUT_FLAGS = ("--rollout.n_episodes", "--rollout.every_n_epochs", "--rollout.max_steps", "--rollout.perturb",
                 "--rollout.n_workers", "--rollout.n_envs", "--rollout.n_videos", "--rollout.video_camera",
                 "--rollout.video_size", "--rollout.video_fps", "--rollout.seed")


def rollouts_off_without_simulator(rollout: RolloutCallback, datamodule: Any, args: list[str]) -> bool:
    """Data without env_args (a robot's own) has no simulator to roll out in: its rollouts are turned
    off, in one line (True: they were on), and a rollout flag on the command line is refused."""
    if getattr(datamodule, "env_args", None) or rollout.n_episodes == 0:
        return False
    if getattr(datamodule, "lerobot", False):
        why = (f"{datamodule.path} has no simulator metadata (env_args; --data.env_task TASK names the robosuite "
               "task of data recorded in one), so there is no simulator to roll out in")
    else:
        why = f"{datamodule.path} has no data.attrs['env_args'], so there is no simulator to roll out in"
    given = flags_given(args, ROLLOUT_FLAGS)
    if given:
        raise UditError(f"{given[0]} sets rollouts, and {why}: drop it")
    rank_zero_info(f"rollouts: off ({why})")
    rollout.n_episodes = 0
    return True


def refuse_unused_filming(args: list[str], n_videos: int, n_episodes: int) -> None:
    """Refuse a filming flag given for rollouts that film nothing. Only flags on the command line: a
    base config's filming settings (udit.yaml's) are rightly unused under ``--rollout.n_videos 0``."""
    given = flags_given(args, ("--rollout.n_videos", "--rollout.video_camera", "--rollout.video_size",
                               "--rollout.video_fps"))
    if n_episodes == 0 and n_videos and "--rollout.n_videos" in given:
        raise UditError(f"--rollout.n_videos {n_videos} films rollouts, and --rollout.n_episodes 0 turns them off: "
                        "give episodes or drop the videos")
    filming = [f for f in given if f != "--rollout.n_videos"]
    if filming and (n_videos == 0 or n_episodes == 0):
        raise UditError(f"{filming[0]} sets how rollouts are filmed, and none is: give --rollout.n_videos N "
                        "(and --rollout.n_episodes) to film the first N")


def refuse_unused_sampling(args: list[str], every: int, n_samples: int, policy_class: type) -> None:
    """Refuse a sampled-action-error flag that would not take effect: a sample count or window count
    with the measurement off, or several samples of a policy whose chunk draws no noise (ACT)."""
    given = flags_given(args, ("--val_action.n_samples", "--val_action.n_windows"))
    if given and every == 0:
        raise UditError(f"{given[0]} sets how the sampled-action error is measured, and "
                        "--val_action.every_n_validations 0 turns it off: give a schedule or drop the flag")
    if "--val_action.n_samples" in given and n_samples > 1 and not policy_class.samples_noise:
        raise UditError(f"--val_action.n_samples {n_samples}: {policy_class.__name__} draws no noise, so every "
                        "sample of a window is the same chunk; it is sampled once (give 1, or drop the flag)")


def refuse_dropped_model_args(args: list[str]) -> None:
    """Refuse a ``--model.<key>`` (or a config's model key) that the chosen policy class does not take.

    When ``--model ACTPolicy`` switches class, jsonargparse keeps the arguments the two classes share
    and drops the others: a ``--model.block cross_attn`` before the switch would vanish. A flag for a
    key the class does not take is refused; so is a config's key unless it is at its default (the base
    config sets the diffusion knobs to theirs), as a shared knob a backbone does not take is. A config
    that names the class itself replaces what the configs before it set.
    """
    import difflib

    import yaml

    classes, chosen, given, typed = policy_classes(), DiffusionPolicy, {}, set()
    for flag, value in _model_flags(args):
        if flag == "--config":
            path = Path(value)
            content = yaml.safe_load(path.read_text() if path.is_file() else value)
            model = content.get("model") if isinstance(content, dict) else None
            if isinstance(model, dict):
                if "class_path" in model:
                    # A config that names the class starts the model section afresh: what the
                    # configs before it set (its base's diffusion knobs) is theirs, not this class's.
                    chosen = classes.get(str(model["class_path"]), chosen)
                    given = {k: v for k, v in given.items() if k in typed}
                given.update(model.get("init_args", {}) if "class_path" in model else model)
        elif flag in ("--model", "--model.class_path"):
            chosen = classes.get(value, chosen)
        else:
            key, _, sub = flag[len("--model."):].removeprefix("init_args.").partition(".")
            given[key] = {sub: yaml.safe_load(value)} if sub else yaml.safe_load(value)
            typed.add(key)
    takes = set(inspect.signature(chosen.__init__).parameters) | set(inspect.signature(Policy.__init__).parameters)
    defaults = {k: p.default for cls in set(classes.values())
                for k, p in inspect.signature(cls.__init__).parameters.items() if k not in takes}
    for key, value in given.items():
        if key not in takes and key in typed:
            close = difflib.get_close_matches(key, sorted(takes - {"self", "kwargs"}), n=1, cutoff=0.75)
            hint = f"; did you mean --model.{close[0]}?" if close else ""
            raise UditError(f"--model.{key} does not apply to {chosen.__name__}, which takes no {key}{hint}")
        if key not in takes and key in defaults and value != defaults[key]:
            raise UditError(f"--model.{key}={value!r} does not apply to {chosen.__name__}, which takes no {key}; "
                            f"leave it at its default {defaults[key]!r}")


def _model_flags(args: list[str]) -> list[tuple[str, str]]:
    """``(flag, value)`` of every ``--config`` and ``--model[.<key>]`` in ``args``, in order."""
    out, i = [], 0
    while i < len(args):
        flag, _, value = args[i].partition("=")
        if flag in ("--config", "-c", "--model") or (flag.startswith("--model.") and flag != "--model.help"):
            if not _ and i + 1 < len(args):
                value, i = args[i + 1], i + 1
            out.append(("--config" if flag == "-c" else flag, value))
        i += 1
    return out


def expand_configs(argv: list[str]) -> list[str]:
    """``--config delta.yaml`` -> ``--config base.yaml --config <delta without its base key>``.

    A config may name the configs it is a delta of (``base: ../udit.yaml``, or a list), relative to
    its own folder; they are given to LightningCLI first, which merges repeated ``--config`` in
    order, so each experiment file holds only what it changes. The files are read as YAML data.
    """
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        # udit.yaml, cpu/dit, udit://grid/x.yaml: a shipped config, where no file of that name is here.
        if arg in ("--config", "-c") and i + 1 < len(argv):
            out += _expand(Path(shipped.resolve(argv[i + 1])), set())
            i += 2
            continue
        if arg.startswith("--config="):
            out += _expand(Path(shipped.resolve(arg.split("=", 1)[1])), set())
        else:
            out.append(arg)
        i += 1
    return out


def _expand(path: Path, seen: set[Path]) -> list[str]:
    import yaml

    if not path.is_file():
        return ["--config", str(path)]  # LightningCLI reports it
    resolved = path.resolve()
    if resolved in seen:
        raise UditError(f"{path}: its base configs include itself")
    try:
        content = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise UditError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    if not isinstance(content, dict) or "base" not in content:
        return ["--config", str(path)]
    bases = content.pop("base")
    bases = [bases] if isinstance(bases, str) else bases
    if not (isinstance(bases, list) and all(isinstance(b, str) for b in bases)):
        raise UditError(f"{path}: 'base' must be a config path or a list of them, got {bases!r}")
    out: list[str] = []
    for base in bases:
        out += _expand(path.parent / base, seen | {resolved})
    return out + ["--config", yaml.safe_dump(content, sort_keys=False)] if content else out
