"""``udit fit --help``: the flags a run is made of (model, data, rollouts, EMA, checkpoints, wandb and
udit's Trainer defaults), each with its default and, for a component, its registered choices.

LightningCLI's own help imports Lightning and prints some 800 lines of the Trainer's documentation
before ``--model.block``; this one is read from udit's source with :mod:`ast` (no module is
imported, nothing is run), so it answers before torch loads. ``udit fit --help_full`` prints
LightningCLI's. tests/test_fit_help.py holds every default and choice here equal to the parser's.
"""

from __future__ import annotations

import ast
import importlib.util
import re
import textwrap
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, NamedTuple

from udit.registry import ENTRY_POINT_GROUP

PACKAGE = Path(__file__).resolve().parents[1]
# Flags that another section sets (LightningCLI links them), so they are not the user's to give.
LINKED = {"model": {"action_dim", "obs_shapes", "env_args", "action_space", "control_hz"},
          "data": {"horizon", "n_obs_steps", "n_action_steps"}}
# The sections read from udit's classes: (file, classes, the first of which owns the docstring).
SECTIONS = {
    "model": ("policy.py", ["DiffusionPolicy", "Policy"],
              "the policy (DiffusionPolicy; --model ACTPolicy for ACT, whose own flags "
              "udit fit --model.help ACTPolicy lists)"),
    "data": ("training/datamodule.py", ["RobomimicDataModule"], None),
    "rollout": ("training/callback.py", ["RolloutCallback"], None),
    "val_action": ("training/metrics.py", ["SampledActionError"], None),
    "ema": ("training/ema.py", ["EMA"], None),
    "best_checkpoints": ("training/callback.py", ["BestCheckpoints"], None),
}
TRAINER_KEYS = ("max_steps", "max_epochs", "accelerator", "devices", "strategy", "precision", "num_nodes",
                "default_root_dir", "check_val_every_n_epoch", "log_every_n_steps", "gradient_clip_val",
                "accumulate_grad_batches")


class Flag(NamedTuple):
    name: str  # --section.key
    kind: str  # the annotation as written, or the registered choices
    default: Any
    help: str


def registered() -> dict[str, list[str]]:
    """Every ``@register(kind, name)`` in the modules of the ``udit.components`` entry points, read
    from their source (a plugin that registers another way is not seen here; the parser sees it)."""
    found: dict[str, set[str]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        spec = importlib.util.find_spec(ep.value.split(":")[0])
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            continue
        for node in ast.walk(ast.parse(Path(spec.origin).read_text())):
            if isinstance(node, ast.Call) and _called(node) == "register" and len(node.args) == 2:
                kind, name = (a.value if isinstance(a, ast.Constant) else None for a in node.args)
                if isinstance(kind, str) and isinstance(name, str):
                    found.setdefault(kind, set()).add(name)
    return {kind: sorted(names) for kind, names in found.items()}


def _called(call: ast.Call) -> str:
    return call.func.attr if isinstance(call.func, ast.Attribute) else getattr(call.func, "id", "")


def _class(tree: ast.Module, name: str) -> ast.ClassDef:
    return next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == name)


def _arg_docs(doc: str | None) -> dict[str, str]:
    """``name: text`` entries of a Google-style ``Args:`` section (``a, b: text`` documents both)."""
    out: dict[str, str] = {}
    lines = (doc or "").split("\n")
    if not any(line.strip() == "Args:" for line in lines):
        return out
    current: list[str] = []
    for line in lines[[line.strip() for line in lines].index("Args:") + 1:]:
        match = re.match(r"^\s{4}(\w+(?:, \w+)*): (.*)$", line)
        if match:
            current = match.group(1).split(", ")
            for key in current:
                out[key] = match.group(2).strip()
        elif line.startswith(" " * 8) and current:
            for key in current:
                out[key] += " " + line.strip()
        elif line.strip():
            current = []
    return {k: v.replace("``", "") for k, v in out.items()}


def _init_args(cls: ast.ClassDef) -> list[tuple[str, ast.expr | None, ast.expr | None]]:
    init = next((n for n in cls.body if isinstance(n, ast.FunctionDef) and n.name == "__init__"), None)
    if init is None:
        return []
    args = init.args.args[1:] + init.args.kwonlyargs
    defaults = [None] * (len(init.args.args) - 1 - len(init.args.defaults)) + init.args.defaults
    defaults += init.args.kw_defaults
    return [(a.arg, a.annotation, d) for a, d in zip(args, defaults, strict=True)]


def _value(node: ast.expr | None, names: dict[str, ast.expr]) -> Any:
    if node is None:
        return None
    node = names.get(ast.unparse(node), node) if isinstance(node, (ast.Name, ast.Attribute)) else node
    try:
        return ast.literal_eval(node)
    except ValueError:
        return ast.unparse(node)


def _kind(annotation: ast.expr | None, choices: dict[str, list[str]], names: dict[str, ast.expr]) -> str:
    if isinstance(annotation, (ast.Name, ast.Attribute)) and ast.unparse(annotation) in names:
        annotation = names[ast.unparse(annotation)]  # an alias: TaskName = Literal[...]
    if isinstance(annotation, ast.Call) and _called(annotation) == "choice" and annotation.args:
        kind = _value(annotation.args[0], {})
        return "{" + ",".join(choices.get(kind, [])) + "}"
    text = ast.unparse(annotation) if annotation is not None else ""
    literal = re.fullmatch(r"Literal\[(.*)\]( \| None)?", text)
    if literal:
        values = [str(v) for v in ast.literal_eval(f"[{literal.group(1)}]")]
        return "{" + ",".join(values) + "}" + (" | None" if literal.group(2) else "")
    return text


def _top_level(tree: ast.Module) -> dict[str, ast.expr]:
    return {node.targets[0].id: node.value for node in tree.body if isinstance(node, ast.Assign)
            and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name)}


def _names(tree: ast.Module) -> dict[str, ast.expr]:
    """What a module's top-level names stand for, as source: its own assignments (``LOWDIM_KEYS =
    [...]``, ``TaskName = Literal[...]``), and those it imports from udit's modules (``from
    udit.chunking import PadAfter``; ``import udit.actions as actions_lib`` gives
    ``actions_lib.ActionSpace``)."""
    out = _top_level(tree)
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module == "udit":  # from udit import actions as actions_lib
            for a in node.names:
                source = PACKAGE / f"{a.name}.py"
                if source.is_file():
                    theirs = _top_level(ast.parse(source.read_text()))
                    out.update({f"{a.asname or a.name}.{k}": v for k, v in theirs.items()})
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("udit."):
            source = PACKAGE.joinpath(*node.module.split(".")[1:]).with_suffix(".py")
            theirs = _top_level(ast.parse(source.read_text())) if source.is_file() else {}
            out.update({a.asname or a.name: theirs[a.name] for a in node.names if a.name in theirs})
        elif isinstance(node, ast.Import):
            for a in node.names:
                source = PACKAGE.joinpath(*a.name.split(".")[1:]).with_suffix(".py")
                if a.name.startswith("udit.") and a.asname and source.is_file():
                    theirs = _top_level(ast.parse(source.read_text()))
                    out.update({f"{a.asname}.{k}": v for k, v in theirs.items()})
    return out


def section_flags(section: str, choices: dict[str, list[str]]) -> list[Flag]:
    file, classes, _ = SECTIONS[section]
    tree = ast.parse((PACKAGE / file).read_text())
    names = _names(tree)
    flags, seen = [], set()
    for name in classes:
        cls = _class(tree, name)
        docs = _arg_docs(ast.get_docstring(cls))
        for key, annotation, default in _init_args(cls):
            if key in seen or key in LINKED.get(section, set()) or key in ("self", "kwargs"):
                continue
            seen.add(key)
            flags.append(Flag(f"--{section}.{key}", _kind(annotation, choices, names), _value(default, names),
                              docs.get(key, "")))
    return flags


def cli_defaults() -> tuple[dict[str, Any], dict[str, Any], list[Flag]]:
    """udit's Trainer and checkpoint defaults and its ``--wandb.*`` flags, from training/cli.py."""
    tree = ast.parse((PACKAGE / "training" / "cli.py").read_text())
    names = _names(tree)
    wandb = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and _called(node) == "add_argument" and node.args:
            flag = _value(node.args[0], {})
            if isinstance(flag, str) and flag.startswith("--wandb."):
                keywords = {k.arg: k.value for k in node.keywords}
                wandb.append(Flag(flag, _kind(keywords.get("type"), {}, names), _value(keywords.get("default"), {}),
                                  _value(keywords.get("help"), {}) or ""))
    return _value(names["TRAINER_DEFAULTS"], {}), _value(names["CHECKPOINT_DEFAULTS"], {}), wandb


def _lines(flags: list[Flag]) -> list[str]:
    """Each flag with its type or choices and default; a help text that documents several flags in a
    row (``width, depth: ...``) follows the last of them, once."""
    out = []
    for i, flag in enumerate(flags):
        default = "" if flag.default is None else f"  (default: {flag.default})"
        out.append(f"  {flag.name} {flag.kind}".rstrip() + default)
        if flag.help and (i + 1 == len(flags) or flags[i + 1].help != flag.help):
            text = re.sub(r":\w+:`~?([^`]+)`", r"\1", flag.help)
            out.append(textwrap.fill(text, 100, initial_indent=" " * 6, subsequent_indent=" " * 6))
    return out


def fit_help(command: str = "fit") -> str:
    choices = registered()
    trainer, checkpoint, wandb = cli_defaults()
    intro = ("Every flag has a default; --config sets many at once (a file, or a shipped config by name: udit "
             "configs), and later flags win. udit fit --print_config prints a config's merged values; udit fit "
             "--help_full prints every flag with Lightning's Trainer documentation (it loads Lightning).")
    parts = [f"usage: udit {command} [--config CONFIG] [--section.key VALUE ...]\n", textwrap.fill(intro, 100) + "\n"]
    for section, (file, classes, description) in SECTIONS.items():
        doc = ast.get_docstring(_class(ast.parse((PACKAGE / file).read_text()), classes[0])) or ""
        title = description or doc.split("\n")[0].rstrip(".").replace("``", "")
        parts.append(f"{section}: {title}")
        parts += _lines(section_flags(section, choices))
        parts.append("")
    parts.append("checkpoint: Lightning's ModelCheckpoint, with udit's defaults (every flag: --help_full)")
    parts += [f"  --{key}  (default: {value})" for key, value in checkpoint.items()]
    parts.append("\nwandb: the Weights & Biases run")
    parts += _lines(wandb)
    parts.append("\ntrainer: Lightning's Trainer (the most used; every flag: --help_full)")
    parts += [f"  --trainer.{key}" + (f"  (default: {trainer[key]})" if key in trainer else "") for key in TRAINER_KEYS]
    parts.append("\nother: --seed_everything (default: 0), --ckpt_path (a checkpoint to resume, or last)")
    return "\n".join(parts) + "\n"
