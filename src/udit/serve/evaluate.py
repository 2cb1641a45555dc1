"""``udit eval --server URL``: the episodes of ``udit eval``, acted by a served policy."""

from __future__ import annotations

from pathlib import Path

from udit.errors import UditError
from udit.serve.client import PolicyClient
from udit.sim.collect import check_writable
from udit.sim.evaluate import Evaluation
from udit.training.checkpoints import check_evaluation, evaluate_agent


def evaluate_server(url: str, token: str | None, n_episodes: int, seed: int, max_steps: int | None, out: str | None,
                    n_videos: int, video_dir: str | None, video_camera: str, video_size: int,
                    timeout_s: float = 30.0, perturb: list[str] | None = None,
                    contact_sheet: str | None = None, video_fps: int = 10) -> Evaluation | None:
    """The server's policy over seeds ``seed .. seed + n_episodes - 1``, in the environment its
    ``info`` names; seed for seed the episodes of in-process ``udit eval`` of the served checkpoint."""
    check_evaluation(n_episodes, seed, 0, 1, n_videos, video_size, perturb, contact_sheet, out)
    if out:
        check_writable(Path(out), "--out")
    with PolicyClient(url, token, timeout_s) as client:
        env_args = client.info.get("env_args")
        if not env_args:
            raise UditError(f"--server {url}: the served policy has no env_args to build its environment")
        return evaluate_agent(client, env_args, client.url, "server", Path("."), Path("."), n_episodes, seed,
                              max_steps, 0, out, n_videos, video_dir, video_camera, video_size,
                              record={"server": client.url, "policy": client.info.get("policy"),
                                      "ckpt_path": client.info.get("source"), "seed": seed,
                                      "sampling": client.info.get("sampling")}, perturb=perturb,
                              contact_sheet=contact_sheet, video_fps=video_fps)
