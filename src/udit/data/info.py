"""What a robomimic HDF5 file or a LeRobot v3.0 dataset holds: demos (episodes) and their lengths,
observation keys, action ranges, filter keys (splits), the environment and whether simulator states
are stored (``udit data info``).

Only the metadata and the actions are read, so a large camera dataset is summarised in seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from udit.data.lerobot import ACTION_FEATURES, SPLIT_SEED, LeRobotFolder, read_layout
from udit.data.robomimic import (
    check_action_shape,
    check_values,
    demo_index,
    open_robomimic,
    parse_env_args,
    read_dataset,
)
from udit.errors import UditError


def dataset_info(path: str | Path) -> dict[str, Any]:
    """A JSON-ready summary of the robomimic file or LeRobot folder at ``path``; a malformed one is a
    one-line UditError."""
    path = Path(path)
    if path.is_dir():
        return lerobot_info(path)
    with open_robomimic(path) as f:
        data = f["data"]
        demos = sorted((n for n in data if demo_index(n) >= 0), key=demo_index)
        groups = [data[name] for name in demos]
        actions, lengths = _actions(path, demos, groups, "actions")
        # actions_abs is udit's addition (absolute controller goals); robomimic's files do not hold it.
        absolute = _actions(path, demos, groups, "actions_abs")[0] if any("actions_abs" in g for g in groups) else None
        text = data.attrs.get("env_args")
        env_args = None if text is None else parse_env_args(text, f"{path}: data.attrs['env_args']")
        return {
            "path": str(path),
            "n_demos": len(demos),
            "n_samples": int(sum(lengths)),
            "lengths": {"min": int(min(lengths)), "mean": float(np.mean(lengths)), "max": int(max(lengths))},
            "obs": _obs(path, demos, groups, lengths),
            "actions": actions,
            **({"actions_abs": absolute} if absolute else {}),
            "filter_keys": _filter_keys(f),
            "env": None if env_args is None else environment(env_args),
            "states": _states(groups, lengths),
        }


def lerobot_info(path: Path) -> dict[str, Any]:
    """``dataset_info`` of a LeRobot v3.0 folder: the same summary, with its features' names, its rate,
    robot, tasks and splits, and which statistics udit normalises with."""
    data = LeRobotFolder(path)
    lengths = [int(n) for n in data.episodes["length"]]
    names = data.names
    actions = {}
    for key, feature in ACTION_FEATURES.items():
        if feature in data.features:
            read = data.rows(names, [feature])
            for name, a in zip(names, read[feature]):
                check_action_shape(data.episode_file(name), f"{feature} of {name}", a)
                check_values(data.episode_file(name), f"{feature} of {name}", a)
            stacked = np.concatenate(read[feature])
            actions[key] = {"shape": list(stacked.shape[1:]), "dtype": str(stacked.dtype), "n_demos": len(names),
                            "min": stacked.min(0).tolist(), "max": stacked.max(0).tolist(), "feature": feature}
    # Every stored column is read as training would read it, so a shape that disagrees with its feature is
    # found here too (camera frames are not decoded).
    data.rows(names, [f.name for f in data.obs_features().values() if not f.camera])
    env_args = data.env_args()
    layout = read_layout(path, [], "delta")
    splits = {k: len(v) for k, v in data.filter_keys().items()}
    validation = ("the 'valid' split" if "valid" in splits else
                  f"a seeded tenth of the training episodes (seed {SPLIT_SEED})" if layout.valid else "none")
    has_stats = (path / "meta" / "stats.json").is_file()
    return {
        "path": str(path),
        "format": {"name": "LeRobot", "codebase_version": data.info["codebase_version"], "fps": data.fps,
                   "robot_type": data.info.get("robot_type"), "tasks": _tasks(path)},
        "n_demos": len(names),
        "n_samples": int(sum(lengths)),
        "lengths": {"min": min(lengths), "mean": float(np.mean(lengths)), "max": max(lengths)},
        "obs": {k: {"shape": list(f.shape), "dtype": "uint8" if f.camera else f.dtype, "n_demos": len(names),
                    "feature": f.name, **({"stored": f.dtype} if f.camera else {})}
                for k, f in data.obs_features().items()},
        **actions,
        "filter_keys": splits,
        "split": {"train": len(layout.train), "valid": len(layout.valid), "validation": validation},
        "normaliser": ("the training episodes' own min and max (udit does not use meta/stats.json"
                       + (")" if has_stats else "; the dataset has none)")),
        "env": None if env_args is None else environment(env_args),
        "states": {"n_demos": len(names) if "sim_state" in data.features else 0,
                   "dim": data.features["sim_state"].shape[0] if "sim_state" in data.features else None,
                   "model_file": len(names) if "udit/model_file" in data.episodes else 0},
    }


def _tasks(path: Path) -> list[str]:
    """meta/tasks.parquet's task texts (its pandas index, as LeRobot writes it), where it is readable."""
    import pyarrow.parquet as pq

    file = path / "meta" / "tasks.parquet"
    if not file.is_file():
        return []
    table = pq.read_table(file)
    for name in ("task", "__index_level_0__"):
        if name in table.column_names:
            return [str(t) for t in table.column(name).to_pylist()]
    return []


def _actions(path: Path, demos: list[str], groups: list[h5py.Group], key: str) -> tuple[dict[str, Any], list[int]]:
    """Width, dtype and per-dimension range of one action key over the demos that hold it (``actions``:
    every demo must), checked as training checks them; and each such demo's number of steps."""
    arrays = []
    for name, group in zip(demos, groups):
        if key not in group:
            if key == "actions":
                raise UditError(f"{path}: data/{name} has no 'actions' (expected robomimic's per-step actions)")
            continue
        a = read_dataset(path, group, key)
        check_action_shape(path, f"data/{name}/{key}", a)
        if arrays and a.shape[1] != arrays[0].shape[1]:
            raise UditError(f"{path}: data/{name}/{key} has width {a.shape[1]}, expected {arrays[0].shape[1]} "
                            f"like the demos before it")
        check_values(path, f"data/{name}/{key}", a)
        arrays.append(a)
    stacked = np.concatenate(arrays)
    summary = {"shape": list(stacked.shape[1:]), "dtype": str(stacked.dtype), "n_demos": len(arrays),
               "min": stacked.min(0).tolist(), "max": stacked.max(0).tolist()}
    return summary, [len(a) for a in arrays]


def _obs(path: Path, demos: list[str], groups: list[h5py.Group], lengths: list[int]) -> dict[str, Any]:
    """Every observation key of any demo: its per-step shape and dtype, and in how many demos it is."""
    keys: dict[str, dict[str, Any]] = {}
    for name, group, length in zip(demos, groups, lengths):
        if "obs" not in group:
            continue
        for key, dataset in group["obs"].items():
            if not isinstance(dataset, h5py.Dataset):
                continue
            steps = dataset.shape[0] if dataset.ndim else 0
            if steps != length:
                raise UditError(f"{path}: data/{name}/obs/{key} has {steps} steps, expected {length} like its actions")
            entry = keys.setdefault(key, {"shape": list(dataset.shape[1:]), "dtype": str(dataset.dtype),
                                          "n_demos": 0})
            if list(dataset.shape[1:]) != entry["shape"]:
                raise UditError(f"{path}: data/{name}/obs/{key} has steps of shape {list(dataset.shape[1:])}, "
                                f"expected {entry['shape']} like the demos before it")
            entry["n_demos"] += 1
    return keys


def _filter_keys(f: h5py.File) -> dict[str, int]:
    """Each ``mask/<name>`` filter key and how many demos it lists."""
    if "mask" not in f:
        return {}
    return {name: int(dataset.shape[0]) for name, dataset in f["mask"].items()
            if isinstance(dataset, h5py.Dataset) and dataset.ndim == 1}


def _states(groups: list[h5py.Group], lengths: list[int]) -> dict[str, Any]:
    """How many demos store one flattened simulator state per step (what ``udit data play`` replays),
    the state's width when they agree, and how many keep their MJCF model (``model_file``)."""
    widths = [int(g["states"].shape[1]) for g, n in zip(groups, lengths)
              if "states" in g and g["states"].ndim == 2 and g["states"].shape[0] == n]
    return {"n_demos": len(widths), "dim": widths[0] if widths and len(set(widths)) == 1 else None,
            "model_file": sum(1 for g in groups if "model_file" in g.attrs)}


def environment(env_args: dict[str, Any]) -> dict[str, Any]:
    """The parts of env_args a reader wants to see: the task, robosuite version, robots, arm controller
    (robosuite 1.4's flat ``type`` or 1.5's composite with its body parts) and cameras."""
    kwargs = env_args["env_kwargs"]
    robots = kwargs.get("robots")
    controller = kwargs.get("controller_configs")
    described, input_type = None, None
    if isinstance(controller, dict) and isinstance(controller.get("body_parts"), dict):
        # A composite config lists every body part robosuite knows; a single-arm robot uses only the right arm.
        arm = controller["body_parts"].get("right")
        arm = arm if isinstance(arm, dict) else {}
        described = f"{controller.get('type', 'composite')} (right arm: {arm.get('type', 'none')})"
        input_type = arm.get("input_type")
    elif isinstance(controller, dict):  # robosuite 1.4's flat arm controller: udit maps control_delta to input_type
        described = controller.get("type")
        if "control_delta" in controller:
            input_type = "delta" if controller["control_delta"] else "absolute"
    cameras = kwargs.get("camera_names") if kwargs.get("use_camera_obs") else None
    return {
        "env_name": env_args["env_name"],
        "env_version": env_args.get("env_version"),
        "type": env_args.get("type"),
        "robots": _names(robots),
        "controller": described,
        "input_type": input_type,
        "control_freq": kwargs.get("control_freq"),
        "cameras": _names(cameras),
    }


def _names(value: Any) -> list[str] | None:
    """robosuite takes one name or a list of them (robots, cameras)."""
    if isinstance(value, str):
        return [value]
    return [str(v) for v in value] if isinstance(value, list) else None


def format_info(info: dict[str, Any]) -> str:
    """``dataset_info``'s summary as the text ``udit data info`` prints."""
    n = info["n_demos"]
    lengths = info["lengths"]
    lerobot = info.get("format")
    lines = [info["path"]]
    if lerobot:
        tasks = lerobot["tasks"]
        lines.append(f"format        LeRobot {lerobot['codebase_version']}, {lerobot['fps']:g} fps, robot "
                     f"{lerobot['robot_type'] or 'not named'}, {len(tasks)} task{'s' * (len(tasks) != 1)}"
                     + (f" ({'; '.join(tasks[:3])})" if tasks else ""))
    unit = "episodes" if lerobot else "demos"
    lines += [f"{unit:<13} {n}, {info['n_samples']} samples; length min {lengths['min']}, "
              f"mean {lengths['mean']:.1f}, max {lengths['max']}",
              "observations  (shape per step)" + ("; key, shape, dtype, feature" if lerobot else "")]
    width = max((len(k) for k in info["obs"]), default=0)
    for key, obs in info["obs"].items():
        where = "" if obs["n_demos"] == n else f"  (in {obs['n_demos']} of {n} demos)"
        feature = f"  {obs['feature']}" + (f" ({obs['stored']})" if "stored" in obs else "") if lerobot else ""
        lines.append(f"  {key:<{width}}  {str(obs['shape']):<12} {obs['dtype']:<8}{feature}{where}".rstrip())
    for key in ("actions", "actions_abs"):
        if key in info:
            a = info[key]
            where = "" if a["n_demos"] == n else f"  (in {a['n_demos']} of {n} demos)"
            lines.append(f"{key:<13} {a['shape']} {a['dtype']}{where}" + (f"  {a['feature']}" if lerobot else ""))
            lines += [f"  {bound}  " + " ".join(f"{v:8.3f}" for v in a[bound]) for bound in ("min", "max")]
    masks = ", ".join(f"{k} {v}" for k, v in info["filter_keys"].items())
    if lerobot:
        split = info["split"]
        lines.append(f"splits        {masks or 'none'}; udit trains on {split['train']} episodes and validates on "
                     f"{split['valid']}: {split['validation']}")
        lines.append(f"normaliser    {info['normaliser']}")
    else:
        lines.append(f"filter keys   {masks or 'none (every demo trains; no validation split)'}")
    lines.append(f"environment   {_describe_env(info['env'] or ('lerobot' if lerobot else None))}")
    states = info["states"]
    if states["n_demos"]:
        dim = f"[{states['dim']}]" if states["dim"] is not None else "of varying width"
        scope = "every demo" if states["n_demos"] == n else f"{states['n_demos']} of {n} demos"
        model = "every demo" if states["model_file"] == n else f"{states['model_file']} of {n} demos"
        lines.append(f"states        {dim} per step in {scope}; MJCF model (model_file) in {model}")
    else:
        lines.append("states        none (udit data play needs them" + (", or a camera to film)" if lerobot else ")"))
    return "\n".join(lines)


def _describe_env(env: dict[str, Any] | None) -> str:
    if env is None:
        return "none (no data.attrs['env_args']: no rollouts or replays)"
    if env == "lerobot":
        return "none (no simulator metadata: rollouts are off unless --data.env_task TASK names its robosuite task)"
    parts = [env["env_name"] + (f" (robosuite {env['env_version']})" if env["env_version"] else "")]
    if env["robots"]:
        parts.append(f"robots {', '.join(env['robots'])}")
    if env["controller"]:
        parts.append(f"controller {env['controller']}" + (f", {env['input_type']} input" if env["input_type"] else ""))
    if env["control_freq"]:
        parts.append(f"{env['control_freq']} Hz")
    if env["cameras"]:
        parts.append(f"cameras {', '.join(env['cameras'])}")
    return ", ".join(parts)
