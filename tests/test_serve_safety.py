"""Safe to put on a robot (issue 33): actions within the training range, a deadline the robot loop
can catch, sessions that belong to their connection, tokens that stay out of ``ps``, CURVE, and a
fuzz of hostile requests through a real server and client."""

from __future__ import annotations

import collections
import json
import stat
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
import zmq
from test_export import OBS, fitted, observations, save
from test_serve import reply, served, small

from udit.checkpoints import load_policy
from udit.errors import DeadlineExceeded, NonFiniteAction, UditError
from udit.evaluation import EvalSpec
from udit.policy import DiffusionPolicy
from udit.serve.client import PolicyClient
from udit.serve.protocol import decode_arrays, decode_header, encode, read_token
from udit.serve.server import PolicyServer

TOKEN = "0123456789abcdef-token"
GOOD = {k: np.zeros((2, *s), np.float32) for k, s in OBS.items()}


def outside(policy: DiffusionPolicy) -> torch.Tensor:
    """A whole chunk whose every value is three training ranges beyond the data's largest action."""
    low, high = policy.normalizer.bounds("action")
    return (high + 3 * (high - low)).expand(1, policy.hparams.horizon, 7).clone()


def test_a_chunk_outside_the_training_range_comes_back_clipped_or_with_report_unclipped_and_counted(
        monkeypatch: pytest.MonkeyPatch) -> None:
    policy = small("udit")
    low, high = (b.numpy() for b in policy.normalizer.bounds("action"))
    assert np.array_equal(low, -np.arange(1, 8)) and np.array_equal(high, 2 * np.arange(1, 8))  # the data's range
    chunk = outside(policy)
    monkeypatch.setattr(policy, "env_chunk", lambda obs, generators=None: chunk)
    n = policy.geometry.n_action_steps
    obs = observations(policy, 1, seed=0)[0]

    policy.reset(seed=0)
    assert np.array_equal(policy.act(obs), high)  # clipped, in act (eval and rollouts act so)
    assert policy.last_out_of_range == n * 7
    policy.set_out_of_range("report").reset(seed=0)
    assert np.array_equal(policy.act(obs), chunk[0, 0].numpy())  # as it was, and counted
    assert policy.last_out_of_range == n * 7 and policy.out_of_range_values == 2 * n * 7
    with pytest.raises(UditError, match=r"^--out_of_range 'wrap': expected one of clip, report$"):
        policy.set_out_of_range("wrap")
    monkeypatch.setattr(policy, "env_chunk", lambda obs, generators=None: torch.full_like(chunk, float("inf")))
    policy.set_out_of_range("clip").reset(seed=0)
    with pytest.raises(NonFiniteAction):  # an overflow is never clipped into an action
        policy.act(obs)
    monkeypatch.setattr(policy, "env_chunk", lambda obs, generators=None: chunk)

    for mode, expected in (("clip", np.broadcast_to(high, (n, 7))), ("report", chunk[0, :n].numpy())):
        with served(policy, out_of_range=mode) as server, PolicyClient(server.url) as client:
            assert client.info["out_of_range"] == mode
            client.reset(seed=0)
            assert np.array_equal(client.predict(GOOD), expected)
            assert client.last_reply["out_of_range"] == n * 7 and client.out_of_range_values == n * 7


def test_a_checkpoint_saved_before_the_range_was_kept_loads_with_the_range_its_normaliser_implies(
        tmp_path: Path) -> None:
    policy = small("udit")
    state = {k: v for k, v in policy.state_dict().items() if not k.endswith((".low", ".high"))}
    torch.save({"state_dict": state, "hyper_parameters": dict(policy.hparams),
                "policy_class": "udit.policy.DiffusionPolicy"}, tmp_path / "old.ckpt")
    old = load_policy(str(tmp_path / "old.ckpt"), "cpu")
    for got, expected in zip(old.normalizer.bounds("action"), policy.normalizer.bounds("action"), strict=True):
        assert torch.allclose(got, expected, rtol=1e-6, atol=1e-6)
    old.reset(seed=0)
    assert old.act(observations(old, 1, seed=0)[0]).shape == (7,)


def test_udit_eval_counts_what_it_reports_and_refuses_report_where_it_cannot_count(udit_here: Callable,
                                                                                  tmp_path: Path) -> None:
    with pytest.raises(UditError, match=r"^--out_of_range report counts the values in this process: it does not "
                                        r"combine with --n_workers 2"):
        EvalSpec(out_of_range="report", n_workers=2).check()
    done = udit_here("eval", "--server", "tcp://127.0.0.1:1", "--out_of_range", "report", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "--out_of_range applies to a policy evaluated here, not to --server" in done.stderr
    from udit.evaluation import out_of_range

    policy = small("udit").set_out_of_range("report")
    policy.out_of_range_values = 12
    assert out_of_range(policy, n_workers=0) == {"mode": "report", "values": 12}
    assert out_of_range(policy, n_workers=2) is None  # the workers' chunks were not seen here


def test_a_missed_deadline_raises_for_the_robot_loop_and_its_late_reply_is_never_taken(
        monkeypatch: pytest.MonkeyPatch) -> None:
    policy = small("udit")
    predict, calls = policy.predict_action, []

    def slow_first(obs: dict, generators: object = None) -> torch.Tensor:
        calls.append(1)
        if len(calls) == 1:
            time.sleep(0.6)
            return torch.full((1, policy.geometry.n_action_steps, 7), 1.0)  # the late chunk, recognisable
        return predict(obs, generators)

    monkeypatch.setattr(policy, "predict_action", slow_first)
    obs = observations(policy, 1, seed=0)[0]
    with served(policy) as server, PolicyClient(server.url) as client:
        client.reset(seed=4)
        start = time.monotonic()
        with pytest.raises(DeadlineExceeded, match=r": no reply to request 3 by its deadline: hold or stop the robot, "
                                                   r"then reset\(\)$"):
            client.act(obs, deadline_s=0.2)
        assert time.monotonic() - start < 0.5
        with pytest.raises(UditError, match=r"request 3 missed its deadline; reset\(\) before acting again$"):
            client.act(obs)
        time.sleep(0.6)  # the late reply has arrived by now
        client.reset(seed=4)
        action = client.act(obs, deadline_s=5)
        assert client.last_reply["id"] == 5 and client.last_reply["chunk"] == 0
    policy.reset(seed=4)
    monkeypatch.setattr(policy, "predict_action", predict)
    assert np.array_equal(action, policy.act(obs))
    with pytest.raises(UditError, match=r"^deadline_s 0: must be a number of seconds > 0$"):
        client.act(obs, deadline_s=0)


def test_sessions_belong_to_their_connection() -> None:
    policy = small("udit")
    window = {k: v[None].repeat(2, 0) for k, v in observations(policy, 1, seed=1)[0].items()}
    expected = policy.predict_action({k: torch.from_numpy(v)[None] for k, v in window.items()},
                                     [torch.Generator().manual_seed(7)])[0].numpy()
    with served(policy, max_sessions=64, max_sessions_per_client=4) as server, \
            PolicyClient(server.url) as owner, PolicyClient(server.url) as other:
        owner.reset(seed=7)
        for i in range(1100):  # the other client's resets evict only its own sessions
            other.session = f"flood{i}"
            other.request("reset", seed=i)
        assert sorted(collections.Counter(peer for peer, _ in server.sessions).values()) == [1, 4]
        other.session = owner.session  # sent in clear: anyone on the path can read it
        with pytest.raises(UditError, match=rf"act refused: session '{owner.session}' belongs to another "
                                            r"connection: a client acts only on the sessions it reset itself$"):
            other.predict(window)
        other.reset(seed=0)  # a reset of that id makes the other client's own session, not the owner's
        other.predict(window)
        assert np.array_equal(owner.predict(window), expected)  # chunk 0 of seed 7: undisturbed

    # At the server's limit a new session replaces the oldest of the connection that holds the most.
    with served(policy, max_sessions=3, max_sessions_per_client=2) as server, \
            PolicyClient(server.url) as a, PolicyClient(server.url) as b, PolicyClient(server.url) as c:
        a.reset(seed=0)
        for client in (b, c):
            for i in range(2):
                client.session = f"s{i}"
                client.reset(seed=i)
        assert sorted(s for _, s in server.sessions) == sorted(["s1", "s1", a.session])
        assert np.isfinite(a.predict(window)).all()
    with pytest.raises(UditError, match=r"^--max_sessions_per_client 0: must be in 1\.\.--max_sessions \(1024\)$"):
        PolicyServer(policy, port=0, max_sessions_per_client=0)


def test_a_token_comes_from_a_file_or_the_environment_and_a_short_one_is_refused(
        tmp_path: Path, udit_here: Callable, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "token").write_text(f"{TOKEN}\n")
    (tmp_path / "short").write_text("hunter2\n")
    assert read_token(token_file=str(tmp_path / "token")) == TOKEN
    assert read_token(environ={"UDIT_TOKEN": TOKEN}) == TOKEN and read_token(environ={}) is None
    with pytest.raises(UditError, match=r"^--token: a token must be at least 16 characters with no surrounding "
                                        r"spaces, got 6 \(make one with: openssl rand -hex 16\)$"):
        PolicyServer(small("act"), port=0, token="s3cret")
    ckpt = save(small("act"), tmp_path / "p.ckpt")
    for args, lines in (
        (["--token_file", "short"], ["udit: error: --token_file short: a token must be at least 16 characters"]),
        (["--token_file", "missing"], ["udit: error: --token_file missing: no such file"]),
        (["--token", TOKEN, "--token_file", "token"], [
            "udit serve: warning: --token is visible to every user of this machine (ps); give it with "
            "--token_file PATH or the UDIT_TOKEN environment variable",
            "udit: error: give the token once: --token or --token_file, not both"]),
    ):
        done = udit_here("serve", "--ckpt_path", str(ckpt), "--port", "0", *args, cwd=tmp_path)
        assert done.returncode == 2 and len(done.stderr.splitlines()) == len(lines), done.stderr
        assert all(got.startswith(want) for got, want in zip(done.stderr.splitlines(), lines, strict=True))
    monkeypatch.setenv("UDIT_TOKEN", "short")
    done = udit_here("serve", "--ckpt_path", str(ckpt), "--port", "0", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.startswith("udit: error: UDIT_TOKEN: a token must be at least 16")

    policy = small("act")
    with served(policy, token=TOKEN) as server:
        monkeypatch.setenv("UDIT_TOKEN", TOKEN)
        with PolicyClient(server.url) as client:  # the environment's token
            client.reset(seed=0)
            assert client.act(observations(policy, 1, seed=0)[0]).shape == (7,)
        monkeypatch.delenv("UDIT_TOKEN")
        with PolicyClient(server.url, token_file=str(tmp_path / "token")) as client:
            client.reset(seed=0)
        with pytest.raises(UditError, match="info refused: missing or wrong token"):
            PolicyClient(server.url)


@pytest.mark.skipif(not zmq.has("curve"), reason="this libzmq has no CURVE")
def test_a_curve_server_serves_only_the_clients_holding_its_keys(tmp_path: Path, udit_here: Callable) -> None:
    done = udit_here("serve", "keygen", "keys", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    keys = tmp_path / "keys"
    assert sorted(p.name for p in keys.iterdir()) == ["client.key", "client.key_secret", "server.key",
                                                      "server.key_secret"]
    assert all(stat.S_IMODE((keys / n).stat().st_mode) == 0o600 for n in ("client.key_secret", "server.key_secret"))
    again = udit_here("serve", "keygen", "keys", cwd=tmp_path)
    assert again.returncode == 2 and again.stderr.splitlines() == [
        "udit: error: udit serve keygen keys: server.key exists already; keys are never replaced (choose a new folder)"]
    assert udit_here("serve", "keygen", "strangers", cwd=tmp_path).returncode == 0
    strangers = tmp_path / "strangers"
    (strangers / "server.key").unlink()
    (strangers / "server.key").write_bytes((keys / "server.key").read_bytes())  # knows the server, not a client key

    policy = small("act")
    with served(policy, curve=str(keys)) as server:
        with pytest.raises(UditError, match=r"no reply to request 1 in 0\.5 s \(is udit serve running there\?\)"):
            PolicyClient(server.url, timeout_s=0.5)  # in clear
        with pytest.raises(UditError, match=r"no reply to request 1 in 0\.5 s \(is udit serve running there, with "
                                            r"these CURVE keys\?\)"):
            PolicyClient(server.url, timeout_s=0.5, curve=str(strangers))
        with PolicyClient(server.url, curve=str(keys)) as client:
            client.reset(seed=0)
            assert client.act(observations(policy, 1, seed=0)[0]).shape == (7,)
    with pytest.raises(UditError, match=r"^--curve_keys .*nowhere: Invalid certificate file: .*server\.key_secret "
                                        r"\(make the keys with: udit serve keygen DIR\)$"):
        PolicyServer(policy, port=0, curve=str(tmp_path / "nowhere"))


def _hostile(rng: np.random.Generator, session: str) -> tuple[list[bytes], bool]:
    """One random request of ``session`` (after its reset): (its frames, whether the policy may answer it)."""
    kind = rng.integers(12)
    arrays = {k: rng.normal(0, 2, (2, *s)).astype(np.float32) for k, s in OBS.items()}
    key = str(rng.choice(list(OBS)))
    header: dict = {"op": "act", "id": int(rng.integers(1 << 30)), "session": session, "chunk": 0}
    if kind == 0:
        arrays[key] = np.full_like(arrays[key], float(rng.choice([1e30, -1e30, 3e38, 1e6])))  # huge
    elif kind == 1:
        arrays[key] = np.full_like(arrays[key], float(rng.choice([1e-38, -1e-45, 0.0])))  # tiny, subnormal
    elif kind == 2:
        arrays[key].flat[rng.integers(arrays[key].size)] = rng.choice([np.nan, np.inf, -np.inf])
    elif kind == 3:
        arrays[key] = arrays[key].astype(rng.choice([np.float64, np.int64, np.uint8]))  # wrong dtype
    elif kind == 4:
        shape = tuple(int(n) for n in rng.integers(0, 4, rng.integers(0, 4)))
        if shape == arrays[key].shape:
            shape = (*shape, 1)
        arrays[key] = rng.normal(size=shape).astype(np.float32)  # wrong shape
    elif kind == 5:
        del arrays[key]
    elif kind == 6:
        arrays["extra"] = np.zeros((2, 3), np.float32)
    elif kind == 7:
        arrays[key] = np.zeros((0, *arrays[key].shape[1:]), np.float32)  # empty
    elif kind == 8:  # a header that lies about its frames
        frames = encode(header, arrays)
        spec = json.loads(frames[0])
        spec["arrays"][0][str(rng.choice(["shape", "dtype", "key"]))] = _odd(rng)
        return [json.dumps(spec).encode(), *frames[1:]], spec == json.loads(frames[0])  # "object" may be its key
    elif kind == 9:  # not a header at all
        return [rng.bytes(int(rng.integers(0, 64))), *encode(header, arrays)[1:]], False
    elif kind == 10:  # a header of the wrong shape
        odd = {"op": _odd(rng), "id": _odd(rng), "session": _odd(rng), "chunk": _odd(rng), "span": _odd(rng),
               "seed": _odd(rng)}
        # Answerable: an odd id or a missing span is still a request.
        return encode({**header, **{k: v for k, v in odd.items() if rng.random() < 0.5}}, arrays), True
    elif kind == 11:
        return [b"[" * 100000 + b"]" * 100000], False  # deep enough to break a recursive parser
    return encode(header, arrays), kind in (0, 1)


def _odd(rng: np.random.Generator) -> object:
    return [None, -1, 2**70, 3.5, "", "x" * 300, [1, [2]], {"a": 1}, True, float("nan"), [1 << 40], [-1],
            "object"][rng.integers(13)]


@pytest.mark.slow  # 3,000 requests, a few hundred of them acted on: about 45 s on a loaded 2-core CPU
def test_a_fuzz_of_hostile_requests_gets_finite_in_range_chunks_or_one_line_errors_and_the_server_keeps_serving(
) -> None:
    torch.manual_seed(0)
    policy = fitted(DiffusionPolicy(obs_shapes=OBS, width=16, head_dim=8, num_inference_steps=1)).eval()
    low, high = (b.numpy() for b in policy.normalizer.bounds("action"))
    rng = np.random.default_rng(33)
    answered = refused = 0
    with served(policy, max_message_mb=1) as server, PolicyClient(server.url) as client:
        raw = zmq.Context.instance().socket(zmq.DEALER)
        raw.setsockopt(zmq.LINGER, 0)
        raw.connect(server.url)
        for i in range(3000):
            session = f"fuzz{i % 7}"
            assert reply(raw, encode({"op": "reset", "id": 0, "session": session, "seed": i}))["ok"]
            frames, may_answer = _hostile(rng, session)
            raw.send_multipart(frames)
            assert raw.poll(10000), f"request {i}: no reply"
            got = raw.recv_multipart()
            if frames[0] == b"":  # read as a REQ client's envelope delimiter, and kept before the reply
                assert got[0] == b""
                got = got[1:]
            header = decode_header(got[0])
            if header["ok"]:
                assert may_answer, (i, header)
                action = decode_arrays(header, got[1:])["action"]
                assert action.shape == (policy.geometry.n_action_steps, 7) and action.dtype == np.float32
                assert np.isfinite(action).all() and (action >= low).all() and (action <= high).all()
                answered += 1
            else:
                assert isinstance(header["error"], str) and "\n" not in header["error"] and header["error"], header
                refused += 1
            if i % 500 == 0:  # the robot-side client, between the hostile requests, is served as before
                client.reset(seed=i)
                assert np.isfinite(client.predict(GOOD)).all()
        raw.close()
        client.reset(seed=0)
        action = client.predict(GOOD)
    assert answered > 100 and refused > 2000 and np.isfinite(action).all()
