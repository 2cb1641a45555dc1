"""``udit eval --server URL``: the episodes of ``udit eval``, acted by a served policy."""

from __future__ import annotations

from pathlib import Path

from udit.errors import UditError
from udit.evaluation import EvalSpec, evaluate_agent
from udit.serve.client import PolicyClient
from udit.sim.rollouts import Evaluation


def evaluate_server(url: str, token: str | None, spec: EvalSpec, timeout_s: float = 30.0,
                    curve: str | None = None) -> Evaluation | None:
    """The server's policy over ``spec``'s seeds, in the environment its ``info`` names; seed for seed
    the episodes of in-process ``udit eval`` of the served checkpoint. One request at a time, in this
    process: ``spec``'s workers, lockstep environments and sampling are refused."""
    spec.check()
    defaults = EvalSpec()
    local = [f for f in ("n_workers", "n_envs", "sampler", "num_inference_steps", "timestep_spacing", "out_of_range")
             if getattr(spec, f) != getattr(defaults, f)]
    if local:
        raise UditError(f"{local[0]} applies to a policy evaluated here, not to --server {url} (the server samples "
                        "as its checkpoint was loaded and answers one request at a time)")
    with PolicyClient(url, token, timeout_s, curve=curve) as client:
        env_args = client.info.get("env_args")
        if not env_args:
            raise UditError(f"--server {url}: the served policy has no env_args to build its environment")
        # The server's own account of what it loaded (its files' sha256), as udit eval --out records in-process.
        record = {"server": client.url, "policy": client.info.get("policy"), "ckpt_path": client.info.get("source"),
                  "sha256": client.info.get("sha256"), "seed": spec.seed, "sampling": client.info.get("sampling"),
                  "acting": client.info.get("acting")}
        return evaluate_agent(client, env_args, spec, client.url, record, stem="server", folder=Path("."),
                              rescue_folder=Path("."))
