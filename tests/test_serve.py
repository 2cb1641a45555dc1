"""The policy server: ``udit serve`` answers PolicyClient over ZeroMQ with the chunks the policy
computes in-process, to many clients at once, and keeps serving through malformed requests."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import threading
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
import zmq
from test_export import OBS, POLICIES, fitted, observations, save

from udit.errors import UditError
from udit.policy import ACTPolicy, DiffusionPolicy, Policy
from udit.serve.client import PolicyClient
from udit.serve.protocol import decode_arrays, decode_header, encode
from udit.serve.server import PolicyServer

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def served(policy: Policy, **kwargs: object) -> Iterator[PolicyServer]:
    """``policy`` served on a free loopback port from a thread of this process."""
    server = PolicyServer(policy, port=0, **kwargs)
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, args=(stop,), daemon=True)
    thread.start()
    try:
        yield server
    finally:
        stop.set()
        thread.join()
        server.close()


def small(kind: str) -> Policy:
    torch.manual_seed(0)
    return fitted(POLICIES[kind]()).eval()


def reply(socket: zmq.Socket, frames: list[bytes]) -> dict:
    socket.send_multipart(frames)
    assert socket.poll(5000), "the server did not answer"
    return json.loads(socket.recv_multipart()[0])


def test_the_client_imports_no_torch() -> None:
    code = "import sys, udit.serve.client; assert 'torch' not in sys.modules, sorted(sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]


# Run by an interpreter that has numpy and pyzmq and nothing else: what the robot's venv holds.
ROBOT = """
import importlib.util, sys
import numpy as np
from udit_client import PolicyClient
assert importlib.util.find_spec("torch") is None and importlib.util.find_spec("udit") is None
with PolicyClient(sys.argv[1]) as policy:
    policy.reset(seed=3)
    obs = {k: np.zeros(v["shape"], np.float32) for k, v in policy.info["obs"].items()}  # one step's shape
    actions = np.stack([policy.act(obs) for _ in range(3)])
np.save(sys.argv[2], actions)
"""


@pytest.mark.slow
def test_the_client_distribution_acts_against_udit_serve_from_a_venv_without_torch(tmp_path: Path) -> None:
    """udit-client (client/): its wheel holds udit's own client and protocol files, installs into an
    interpreter with no torch, and acts as the in-process client does."""
    import site
    import venv

    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                            str(tmp_path / "dist"), str(ROOT / "client")], capture_output=True, text=True, timeout=600)
    assert built.returncode == 0, built.stderr[-2000:]
    wheel = next((tmp_path / "dist").glob("udit_client-*.whl"))
    files = zipfile.ZipFile(wheel)
    for name in ("errors.py", "serve/client.py", "serve/protocol.py"):  # udit's own files, not copies of them
        assert files.read(f"udit_client/{name}") == (ROOT / "src" / "udit" / name).read_bytes()
    metadata = files.read(next(n for n in files.namelist() if n.endswith("METADATA"))).decode()
    requires = [line for line in metadata.splitlines() if line.startswith("Requires-Dist:")]
    assert requires == ["Requires-Dist: numpy", "Requires-Dist: pyzmq>=25"]

    robot = tmp_path / "robot"
    venv.create(robot, with_pip=False)  # its own site-packages: no torch, no udit
    deps = tmp_path / "deps"  # numpy and pyzmq, linked from this venv (the robot's pip would fetch them)
    deps.mkdir()
    here = Path(next(p for p in site.getsitepackages() if (Path(p) / "numpy").is_dir()))
    for entry in here.iterdir():
        if entry.name.split("-")[0].split(".")[0] in ("numpy", "zmq", "pyzmq"):
            (deps / entry.name).symlink_to(entry)
    target = tmp_path / "client"
    installed = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                                str(wheel)], capture_output=True, text=True, timeout=300)
    assert installed.returncode == 0, installed.stderr[-2000:]

    policy = small("udit")
    with served(policy) as server, PolicyClient(server.url) as here_client:
        done = subprocess.run([str(robot / "bin" / "python"), "-c", ROBOT, server.url, str(tmp_path / "a.npy")],
                              env={"PYTHONPATH": f"{target}{os.pathsep}{deps}", "PATH": "/usr/bin:/bin"},
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr[-2000:]
        here_client.reset(seed=3)
        obs = {k: np.zeros(s, np.float32) for k, s in OBS.items()}
        expected = np.stack([here_client.act(obs) for _ in range(3)])
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), expected)


@pytest.mark.parametrize("kind", ["udit", "act", "image"])
def test_acting_through_the_server_is_policy_act_exactly(kind: str) -> None:
    policy = small(kind)
    obs = observations(policy, 20, seed=1)  # several chunks, so the session's noise must advance as in-process
    with served(policy) as server, PolicyClient(server.url) as client:
        for seed in (3, 4):
            client.reset(seed=seed)
            remote = np.stack([client.act(o) for o in obs])
            policy.reset(seed=seed)
            local = np.stack([policy.act(o) for o in obs])
            assert remote.dtype == local.dtype and np.array_equal(remote, local)
        info = client.info
    assert info["n_obs_steps"] == 2 and info["n_action_steps"] == policy.geometry.n_action_steps
    # One step's shape of each key, as act takes it; the window's length is n_obs_steps.
    assert info["obs"] == {k: {"shape": s, "dtype": "uint8" if len(s) == 3 else "float32"}
                           for k, s in policy.hparams.obs_shapes.items()}
    assert info["version"] == 2 and info["action_dim"] == 7 and remote.shape == (20, 7)


def test_eight_clients_at_once_each_get_their_own_chunks() -> None:
    """8 concurrent clients, each reply matched to its request (its id, the session's chunk number, and
    the chunk the policy computes in-process for that client's observations and noise). How fast under
    load (8 x 500 requests, latency percentiles) is benchmarks/serve_load.py's to measure."""
    torch.manual_seed(0)
    policy = fitted(DiffusionPolicy(obs_shapes=OBS, width=16, head_dim=8, num_inference_steps=1)).eval()
    n_clients, n_requests = 8, 80
    windows = {c: [{k: np.random.default_rng([c, i]).normal(size=(2, *s)).astype(np.float32) for k, s in OBS.items()}
                   for i in range(n_requests)] for c in range(n_clients)}
    got: dict[int, list[np.ndarray]] = {}
    errors: list[BaseException] = []

    def run(c: int, url: str) -> None:
        try:
            with PolicyClient(url) as client:
                client.reset(seed=1000 + c)
                got[c] = []
                for i, window in enumerate(windows[c]):
                    got[c].append(client.predict(window))
                    assert client.last_reply["chunk"] == i and client.last_reply["id"] == i + 3  # after info, reset
        except BaseException as e:  # noqa: BLE001 - raised again in the test's thread
            errors.append(e)

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with served(policy) as server:
            threads = [threading.Thread(target=run, args=(c, server.url)) for c in range(n_clients)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        assert not errors, errors[0]
        for c in range(n_clients):
            generators = [torch.Generator().manual_seed(1000 + c)]
            expected = [policy.predict_action({k: torch.from_numpy(v)[None] for k, v in w.items()}, generators)[0]
                        for w in windows[c]]
            assert all(np.array_equal(g, e.numpy()) for g, e in zip(got[c], expected, strict=True)), f"client {c}"
    finally:
        torch.set_num_threads(previous)


def test_malformed_requests_get_error_replies_and_the_server_keeps_serving() -> None:
    policy = small("udit")
    good = {k: np.zeros((2, *s), np.float32) for k, s in OBS.items()}
    token = {"token": "s3cret-s3cret-s3cret", "session": "raw"}

    def act(arrays: dict[str, np.ndarray], chunk: int = 0, **header: object) -> list[bytes]:
        return encode({"op": "act", "id": 7, **token, "chunk": chunk, **header}, arrays)

    header = json.dumps({"op": "act", "id": 7, **token, "chunk": 0,
                         "arrays": [{"key": "object", "dtype": "float32", "shape": [2, 10]}]}).encode()
    burst = [
        ([b"\xff\x00 not json"], None, "is not a UTF-8 JSON header"),
        ([b"[1, 2]"], None, "must be a JSON object, got list"),
        (encode({"op": "act", "id": 7, "session": "raw"}), 7, "missing or wrong token"),
        (encode({"op": "act", "id": 7, "session": "raw", "token": "guess"}), 7, "missing or wrong token"),
        (encode({"op": "launch", "id": 7, **token}), 7, "unknown op 'launch': expected one of info, reset, act"),
        (encode({"op": "act", "id": 7, **token, "session": "never-reset", "chunk": 0}, good), 7,
         "session 'never-reset' is unknown: send reset first"),
        (act({"object": good["object"]}), 7, "observation is missing key(s) ['robot0_eef_pos']"),
        (act({**good, "gripper": np.zeros((2, 1), np.float32)}), 7, "key(s) ['gripper'] are not the policy's"),
        (act({**good, "object": np.zeros((2, 9), np.float32)}), 7, "'object' has shape [2, 9], expected [2, 10]"),
        (act({**good, "object": np.zeros((3, 10), np.float32)}), 7,
         "'object' has shape [3, 10], expected [2, 10] (3 frames, the policy sees n_obs_steps=2)"),
        (act({**good, "object": np.zeros((2, 10), np.float64)}), 7, "'object' has dtype float64, expected float32"),
        (act({**good, "object": np.full((2, 10), np.nan, np.float32)}), 7, "'object' holds a non-finite value"),
        ([header, b"\x00" * 7], 7, "array 'object': float32 [2, 10] is 80 bytes, its frame holds 7"),
        ([header], 7, "header 'arrays' lists 1 arrays but the message has 0 array frames"),
        ([header.replace(b'"float32"', b'"object"'), b"\x00" * 80], 7, "dtype 'object' is not one of"),
        (act(good, chunk=5), 7, "header 'chunk' is 5, session 'raw' expects 0: a request was lost or repeated"),
        (act({**good, "object": np.zeros((2, 10, 40000), np.float32)}), None, "over the server's --max_message_mb 1"),
    ]
    with served(policy, token="s3cret-s3cret-s3cret", max_message_mb=1) as server:
        raw = zmq.Context.instance().socket(zmq.DEALER)
        raw.setsockopt(zmq.LINGER, 0)
        raw.connect(server.url)
        assert reply(raw, encode({"op": "reset", "id": 1, **token, "seed": 5}))["ok"]
        for frames, request_id, error in burst:
            answer = reply(raw, frames)
            assert answer["ok"] is False and error in answer["error"], (error, answer)
            assert answer["id"] == request_id and "\n" not in answer["error"]
        # The session survived the burst: its first chunk is still chunk 0 of seed 5's noise.
        raw.send_multipart(act(good))
        assert raw.poll(5000), "the server did not answer"
        frames = raw.recv_multipart()
        chunk = decode_arrays(decode_header(frames[0]), frames[1:])["action"]
        raw.close()
        expected = policy.predict_action({k: torch.from_numpy(v)[None] for k, v in good.items()},
                                         [torch.Generator().manual_seed(5)])[0].numpy()
        assert np.array_equal(chunk, expected)


def test_tokens_and_binds(udit_here: Callable, tmp_path: Path) -> None:
    policy = small("act")
    with pytest.raises(UditError, match=r"^--host 0\.0\.0\.0 is reachable from other machines: give --token"):
        PolicyServer(policy, host="0.0.0.0", port=0)
    ckpt = save(policy, tmp_path / "p.ckpt")
    done = udit_here("serve", "--ckpt_path", str(ckpt), "--host", "0.0.0.0", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.splitlines() == [
        "udit: error: --host 0.0.0.0 is reachable from other machines: give --token SECRET (clients send it), "
        "or serve on 127.0.0.1"]
    with served(policy, token="s3cret-s3cret-s3cret") as server:
        for token in (None, "s3cret-s3cret-s3cre", "s3cret-s3cret-s3cret!"):
            with pytest.raises(UditError, match="info refused: missing or wrong token"):
                PolicyClient(server.url, token=token)
        with PolicyClient(server.url, token="s3cret-s3cret-s3cret") as client:
            client.reset(seed=0)
            assert client.act(observations(policy, 1, seed=0)[0]).shape == (7,)
    with pytest.raises(UditError, match=r"no reply to request 1 in 0\.2 s \(is udit serve running there\?\)"):
        PolicyClient(server.url, timeout_s=0.2)  # that server has stopped


@pytest.mark.parametrize("ahead", [True, 3])
def test_prefetch_conditions_each_later_chunk_k_steps_earlier_and_acts_on_time(ahead: bool | int) -> None:
    policy = small("udit")
    obs = observations(policy, 20, seed=2)
    n, now, k = policy.geometry.n_action_steps, policy.geometry.now, int(ahead)
    with served(policy) as server, PolicyClient(server.url, prefetch=ahead) as client:
        client.reset(seed=9)
        remote = np.stack([client.act(o) for o in obs])
    # As documented: chunk 0 from the window at step 0; chunk j >= 1 from the window ending at step
    # j * n - k, the observation the action that left k - 1 queued was chosen for, and of all it
    # predicts from there the n actions for steps j * n .. j * n + n - 1; the same noise.
    generators = [torch.Generator().manual_seed(9)]
    padded = [obs[0], *obs]  # the first observation fills the whole window

    def window(end: int) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.stack([padded[end][k], padded[end + 1][k]]))[None] for k in OBS}

    chunks = [policy.predict_action(window(0), generators)[0].numpy()]
    for j in (1, 2):
        future = policy.env_actions(policy.env_chunk(window(j * n - k), generators)[:, now:])[0].numpy()
        chunks.append(future[k:k + n])
    assert np.array_equal(remote, np.concatenate(chunks)[:20])
    policy.reset(seed=9)
    assert np.array_equal(remote[:n], np.stack([policy.act(o) for o in obs[:n]]))  # the first chunk is exact


def test_temporal_ensembling_on_the_client_is_acts_own() -> None:
    torch.manual_seed(0)
    ensembled = fitted(ACTPolicy(obs_shapes=OBS, width=32, n_heads=2, ff_dim=64, enc_layers=1, dec_layers=1,
                                 n_action_steps=1, temporal_ensemble=0.01)).eval()
    with pytest.raises(UditError, match=r"ensembles its chunks in-process .* PolicyClient\(url, temporal_ensemble=m\)"):
        PolicyServer(ensembled, port=0)
    plain = ACTPolicy(**{**dict(ensembled.hparams), "temporal_ensemble": None}).eval()
    plain.load_state_dict(ensembled.state_dict())
    obs = observations(plain, 20, seed=3)
    with served(plain) as server, PolicyClient(server.url, temporal_ensemble=0.01) as client:
        client.reset(seed=0)
        remote = np.stack([client.act(o) for o in obs])
    ensembled.reset(seed=0)
    local = np.stack([ensembled.act(o) for o in obs])
    assert np.allclose(remote, local, rtol=0, atol=1e-5)
    plain.reset(seed=0)
    assert not np.allclose(remote[1:], np.stack([plain.act(o) for o in obs])[1:], atol=1e-4)  # it did average
    with pytest.raises(UditError, match="temporal_ensemble requests a chunk at every step: it does not combine"):
        PolicyClient("tcp://127.0.0.1:1", prefetch=True, temporal_ensemble=0.01)


@pytest.mark.parametrize("args, error", [
    ([], "give exactly one of --ckpt_path (evaluate a checkpoint here) and --server URL (through udit serve)"),
    (["--ckpt_path", "x.ckpt", "--server", "tcp://127.0.0.1:5555"], "give exactly one of --ckpt_path"),
    (["--ckpt_path", "x.ckpt", "--token", "s3cret-s3cret-s3cret"],
     "--token is the --server's: a checkpoint evaluated here needs"),
    (["--server", "tcp://127.0.0.1:5555", "--n_workers", "2"],
     "--n_workers applies to a policy evaluated here, not to --server (the server samples as its checkpoint was "
     "trained, clips or reports as its --out_of_range says, and answers one request at a time)"),
])
def test_udit_eval_takes_a_checkpoint_or_a_server(args: list[str], error: str, udit_here: Callable,
                                                  tmp_path: Path) -> None:
    done = udit_here("eval", *args, cwd=tmp_path)
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1 and error in done.stderr


@pytest.mark.slow
def test_udit_eval_through_udit_serve_gives_the_in_process_episodes(tmp_path: Path, udit_here: Callable) -> None:
    from udit.sim.env import default_env_args

    torch.manual_seed(0)
    policy = fitted(DiffusionPolicy(obs_shapes=OBS, width=16, head_dim=8, num_inference_steps=2,
                                    env_args=default_env_args("Lift")))
    ckpt = save(policy, tmp_path / "lift.ckpt")
    server = subprocess.Popen([sys.executable, "-m", "udit.cli", "serve", "--ckpt_path", str(ckpt), "--port", "0",
                               "--device", "cpu"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        banner = server.stdout.readline()
        assert banner.startswith(f"serving {ckpt} (DiffusionPolicy) on tcp://127.0.0.1:"), server.stderr.read()
        url = banner.split(" on ")[1].split(";")[0]
        # Read here: communicate() reads the pipe itself, past what readline's buffer already holds.
        loaded = server.stdout.readline().rstrip("\n")
        acting = server.stdout.readline().rstrip("\n")
        results, conditions, hashes, records = {}, {}, [], []
        for source in (["--ckpt_path", str(ckpt), "--device", "cpu"], ["--server", url]):
            # And under a robustness condition: the environment is built here in both cases, perturbed alike.
            for perturb in ([], ["--perturb", "distractors=2"]):
                out = tmp_path / f"{source[0][2:]}{len(perturb)}.json"
                done = udit_here("eval", *source, "--n_episodes", "3", "--max_steps", "30", "--out", str(out),
                                 *perturb, cwd=tmp_path)
                assert done.returncode == 0, done.stderr
                result = json.loads(out.read_text())
                results[source[0] + " ".join(perturb)] = result["episodes"]
                conditions[source[0] + " ".join(perturb)] = result["perturb"]
                hashes.append(result["sha256"])
                records.append(result)
    finally:
        server.terminate()  # SIGTERM: it stops cleanly
        rest, err = server.communicate(timeout=30)
    assert server.returncode == 0 and "Traceback" not in err, err
    assert loaded == f"loaded {ckpt} (sha256 {hashes[0][str(ckpt)]})" and rest.startswith("stopped after ")
    assert hashes == [hashes[0]] * 4  # a result through the server names the bytes the server loaded
    assert acting.startswith("acting: frozen") and {r["acting"] for r in records} == {"frozen"}
    strip = {k: [{f: e[f] for f in ("seed", "success", "return", "length")} for e in r] for k, r in results.items()}
    assert strip["--ckpt_path"] == strip["--server"] and [e["length"] for e in strip["--server"]] == [30, 30, 30]
    assert strip["--ckpt_path--perturb distractors=2"] == strip["--server--perturb distractors=2"]
    assert conditions == {"--ckpt_path": [], "--server": [], "--ckpt_path--perturb distractors=2": ["distractors=2"],
                          "--server--perturb distractors=2": ["distractors=2"]}


def test_no_non_finite_action_leaves_the_policy_the_server_or_the_client(monkeypatch: pytest.MonkeyPatch) -> None:
    """A finite but absurd observation (every value 1e30) overflowed the normaliser, and the server
    replied ok with an all-NaN chunk: now it is refused where the policy acts, the server's reply to a
    non-finite chunk is an error, and the client refuses one whatever the server sends."""
    import udit.actions as actions_lib

    policy = small("udit")
    good = {k: np.zeros((2, *s), np.float32) for k, s in OBS.items()}
    huge = {**good, "object": np.full((2, 10), 1e30, np.float32)}
    policy.reset(seed=0)
    with pytest.raises(UditError, match=r"^observation 'object' is far outside the range the policy was trained on "
                                        r"\([0-9.e+]+ half-ranges from the middle of its training data, a half-range "
                                        r"counted as at least 0.1 of the key's widest; beyond 100 is refused\): no "
                                        r"action is computed from it$"):
        policy.act({k: v[0] for k, v in huge.items()})
    with served(policy) as server, PolicyClient(server.url) as client:
        client.reset(seed=0)
        with pytest.raises(UditError, match=r"refused: the policy failed: ObservationOutOfRange: observation "
                                            r"'object' is far "):
            client.predict(huge)
        client.reset(seed=0)
        assert np.isfinite(client.predict(good)).all()  # the server serves on

        nan_chunk = torch.full((1, policy.hparams.horizon, 7), float("nan"))
        monkeypatch.setattr(policy, "env_chunk", lambda obs, generators=None: nan_chunk)
        client.reset(seed=0)
        with pytest.raises(UditError, match=r"the policy computed a non-finite action \(NaN or inf\): no action is "
                                            r"sent$"):
            client.predict(good)
        monkeypatch.setattr(actions_lib, "to_env", lambda actions, space: actions)  # a server that sends it anyway
        client.reset(seed=0)
        with pytest.raises(UditError, match=r": the server sent a non-finite action \(NaN or inf\): refused"):
            client.predict(good)


def test_a_wrong_observation_is_one_line_on_the_client_before_anything_is_sent() -> None:
    policy = small("image")  # agentview_image [32, 32, 3] uint8 and robot0_eef_pos [3]
    good = {"agentview_image": np.zeros((32, 32, 3), np.uint8), "robot0_eef_pos": np.zeros(3)}
    cases = [
        ({"agentview_image": good["agentview_image"], "robot0_eef_position": np.zeros(3)},
         "observation is missing key 'robot0_eef_pos' (is 'robot0_eef_position' it?): the policy takes "
         "agentview_image, robot0_eef_pos; it has agentview_image, robot0_eef_position"),
        ({**good, "robot0_eef_pos": np.zeros((2, 3))},
         "observation 'robot0_eef_pos' has shape [2, 3], expected [3] (a window of 2 steps: act takes one step, "
         "predict a window)"),
        ({**good, "robot0_eef_pos": np.zeros(4)},
         "observation 'robot0_eef_pos' has shape [4], expected [3] (one step)"),
        ({**good, "agentview_image": np.zeros((32, 32, 3), np.float32)},
         "observation 'agentview_image' has dtype float32, expected uint8 (a camera image, 0..255)"),
        ({**good, "robot0_eef_pos": np.array(["a", "b", "c"])},
         "observation 'robot0_eef_pos' has dtype <U1, expected real numbers (sent as float32)"),
        ({**good, "robot0_eef_pos": np.array([0.0, np.nan, 0.0])},
         "observation 'robot0_eef_pos' holds a non-finite value (NaN or inf): nothing was sent"),
        ([1, 2], "observation: expected a dict of arrays keyed agentview_image, robot0_eef_pos, got list"),
    ]
    with served(policy) as server, PolicyClient(server.url) as client:
        client.reset(seed=0)
        before = server.n_requests
        for obs, error in cases:
            with pytest.raises(UditError) as refused:
                client.act(obs)
            assert str(refused.value) == error
        with pytest.raises(UditError, match=r"^observation window 'agentview_image' has shape \[32, 32, 3\], "
                                            r"expected \[2, 32, 32, 3\]$"):
            client.predict(good)
        assert server.n_requests == before  # refused here: nothing reached the server
        extra = {**good, "robot0_joint_pos": np.zeros(7)}  # a robot's whole observation: other keys are not sent
        assert client.act(extra).shape == (7,) and server.n_requests == before + 1


def test_info_is_the_contract_a_robot_loop_follows_and_an_older_server_is_still_read() -> None:
    from udit.serve.client import step_specs
    from udit.sim.env import default_env_args, with_input_type

    torch.manual_seed(0)
    lift = fitted(DiffusionPolicy(obs_shapes=OBS, width=16, head_dim=8, control_hz=20.0,
                                  env_args=with_input_type(default_env_args("Lift"), "delta")))
    six_d = fitted(DiffusionPolicy(obs_shapes=OBS, width=16, head_dim=8, action_dim=10, action_space="absolute_6d",
                                   env_args=with_input_type(default_env_args("Lift"), "absolute")))
    infos = {}
    for name, policy in (("delta", lift), ("absolute_6d", six_d)):
        with served(policy.eval()) as server, PolicyClient(server.url) as client:
            infos[name] = client.info
            client.reset(seed=0)
            assert client.act({k: np.zeros(s) for k, s in OBS.items()}).shape == (7,)
    delta, absolute = infos["delta"]["action"], infos["absolute_6d"]["action"]
    assert infos["delta"]["action_dim"] == 7 and infos["absolute_6d"]["action_dim"] == 7  # 6-D rotations go out as 3
    assert infos["delta"]["control_hz"] == 20.0 and infos["absolute_6d"]["control_hz"] is None
    assert delta["known"] and delta["kind"] == "delta" and delta["controller"] == "OSC_POSE"
    assert delta["rotation"].startswith("[3:6] axis-angle rotation change")
    assert delta["gripper"] == "[6] -1 open, 1 closed"
    assert absolute["known"] and absolute["kind"] == "absolute" and "rotation vector" in absolute["rotation"]
    # A version 1 server listed each key's window, [n_obs_steps, *shape]; the client reads either.
    old = {"version": 1, "obs": {"object": {"shape": [2, 10], "dtype": "float32"}}}
    new = {"version": 2, "obs": {"object": {"shape": [10], "dtype": "float32"}}}
    assert step_specs(old) == step_specs(new) == {"object": ((10,), "float32")}


def test_prefetch_beyond_what_a_chunk_covers_is_refused() -> None:
    policy = small("udit")  # horizon 16, n_obs_steps 2, n_action_steps 8: at most 7 steps ahead
    with served(policy) as server:
        with PolicyClient(server.url, prefetch=7) as client:
            assert client.prefetch == 7
        with pytest.raises(UditError, match=r"^prefetch 8: the served policy allows at most 7 \(n_action_steps 8, "
                                            r"horizon 16, n_obs_steps 2: "):
            PolicyClient(server.url, prefetch=8)
    for bad in (-1, 1.5, "2"):
        with pytest.raises(UditError, match=r"must be False, True or a number of control steps >= 1$"):
            PolicyClient("tcp://127.0.0.1:1", prefetch=bad)
