"""A real uvicorn server in a child process on 127.0.0.1: fuzzing, concurrent drones, a
server that disappears mid-flight, and the `fly` / `demo` commands."""

from __future__ import annotations

import hashlib
import json
import math
import threading
import time

import httpx
import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from ciphernav.cli.main import app
from ciphernav.fhe.program import load as load_program
from ciphernav.serve.drone.client import DroneSession, NavClient, encode_observation
from ciphernav.serve.drone.demo import DemoError, best_model, run_demo
from ciphernav.serve.drone.flight import fly
from ciphernav.serve.server.models import default_models_dir
from ciphernav.serve.server.process import ServerProcess
from ciphernav.serve.wire.envelope import Kind, seal
from ciphernav.serve.wire.identity import sign_request
from ciphernav.sim.latency import Latency

#: test ring, and request rates and per-drone sessions that tests' fast flights need
INSECURE = ["--allow-insecure-params", "--drone-rate", "10000", "--drone-burst", "10000",
            "--max-sessions-per-drone", "8"]


@pytest.fixture(scope="module")
def live(models_dir, enrolled, tmp_path_factory):
    log = tmp_path_factory.mktemp("live") / "server.log"
    with ServerProcess(models_dir, drones=enrolled.drones, extra_args=INSECURE, threads=1,
                       log_path=log) as srv:
        yield srv


@pytest.fixture()
def nav(live, enrolled):
    """A client of the live server for drone D1."""
    return lambda **kw: NavClient(live.url, credentials=enrolled.creds["D1"], **kw)


def _malformed(rng: np.random.Generator, i: int, good: DroneSession, upload: bytes,
               obs: bytes) -> tuple[str, str, bytes, str | None, bool]:
    """Request i of the fuzz: (method, path, body, bearer token, signed?), cycling through
    kinds of fault."""
    act, token = f"/v1/sessions/{good.session_id}/act", good.token
    kind = i % 10
    junk = rng.integers(0, 256, int(rng.integers(0, 4096))).astype(np.uint8).tobytes()
    if kind == 0:
        return "POST", act, junk, token, True
    if kind == 1:
        return "POST", act, obs[: int(rng.integers(0, len(obs)))], token, True
    if kind == 2:
        b = bytearray(obs)
        b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
        return "POST", act, bytes(b), token, True
    if kind == 3:
        return "POST", act, obs, "forged", True
    if kind == 4:
        return "POST", f"/v1/sessions/{junk[:8].hex() or 'x'}/act", obs, token, True
    if kind == 5:
        return "POST", "/v1/sessions", junk, None, True
    if kind == 6:
        b = bytearray(upload)
        b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
        return "POST", "/v1/sessions", bytes(b), None, True
    if kind == 7:
        return "POST", "/v1/sessions", upload[: int(rng.integers(0, len(upload)))], None, True
    if kind == 8:
        return "POST", act, seal(Kind.KEYS, [junk]), token, False
    return "DELETE", f"/v1/sessions/{good.session_id}", b"", "x", True


def test_fuzz_then_sessions_still_get_correct_actions(live, nav, enrolled, check_actions):
    client = nav()
    bystander = DroneSession.open(client, "tiny")
    check_actions(bystander, 1, 0)
    upload = seal(Kind.KEYS, [b'{"model": "tiny"}', b"ctx", b"pk", b"mk", b"rk"])
    obs = bystander.seal_observation(
        encode_observation(np.zeros((1, 4, 6), np.uint8), (1, 4, 6)))
    rng = np.random.default_rng(0)
    statuses: dict[int, int] = {}
    with httpx.Client(base_url=live.url, timeout=30) as http:
        for i in range(1200):
            method, path, body, token, sign = _malformed(rng, i, bystander, upload, obs)
            head = sign_request(enrolled.creds["D1"], method, path,
                                hashlib.sha256(body).hexdigest(), len(body),
                                time.time()) if sign else {}
            auth = {"Authorization": f"Bearer {token}"} if token else {}
            resp = http.request(method, path, content=body, headers={**head, **auth})
            statuses[resp.status_code] = statuses.get(resp.status_code, 0) + 1
            assert 400 <= resp.status_code < 500, (i, resp.status_code, resp.text[:200])
            assert resp.json()["error"]["message"]
    assert sum(statuses.values()) == 1200
    check_actions(bystander, 2, 1)
    fresh = DroneSession.open(client, "tiny")
    check_actions(fresh, 2, 2)
    for s in (bystander, fresh):
        s.close()


def test_four_drones_fly_at_once(live, nav, enrolled, check_actions):
    errors: list[BaseException] = []
    before = nav().health()["sessions"]

    def drone(k: int) -> None:
        try:
            client = NavClient(live.url, credentials=enrolled.creds[f"D{k + 1}"])
            session = DroneSession.open(client, "tiny")
            check_actions(session, 6, 10 + k)
            session.close()
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=drone, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors, errors
    assert nav().health()["sessions"] == before


def test_a_vanished_server_leaves_the_drone_flying_its_last_command(models_dir, flight_sim,
                                                                     enrolled):
    srv = ServerProcess(models_dir, drones=enrolled.drones, extra_args=INSECURE,
                        threads=1).start()
    try:
        session = DroneSession.open(NavClient(srv.url, timeout=10,
                                              credentials=enrolled.creds["D1"]), "flight8")
        session.retries = 0  # no fleet to fail over to: each step tries once

        def pull_the_plug(rec) -> None:
            if rec.step == 3:
                srv.kill()

        result = fly(session, 1, seed=0, sim=flight_sim, on_step=pull_the_plug,
                     latency=Latency(0.0))
    finally:
        srv.stop()
    steps = result["per_step"]
    assert all(s["fault"] is None for s in steps[:4])
    later = steps[4:]
    assert later and all(s["fault"] and "ServerUnavailable" in s["fault"] for s in later)
    assert all(s["action"] == [] for s in later)
    # lockstep: one attempt per step, and every step after the plug flies the held command
    assert result["held_steps"] == len(later) == result["steps"] - 4
    assert result["faults"] == len(later) and "unreachable" in result["first_fault"]


def _sent_at(rec: dict, dt: float) -> float:
    """Simulated time at which a flight's decision was sent (`sim.latency`: t = s dt + o)."""
    return rec["step"] * dt + rec["sent_offset"]


def _arrive_step(rec: dict, dt: float) -> int:
    """The first step at or after the time its answer arrived: s + ceil((o + L) / dt)."""
    return rec["step"] + math.ceil((rec["sent_offset"] + rec["latency_seconds"]) / dt - 1e-9)


def test_a_measured_flight_advances_the_world_by_each_decisions_latency(nav, flight_sim):
    session = DroneSession.open(nav(), "flight8")
    result = fly(session, 1, seed=0, sim=flight_sim)
    session.close()
    dt = flight_sim.dt
    decisions = result["per_step"]
    assert result["latency"] == "measured" and result["faults"] == 0
    for rec in decisions:
        assert rec["arrive_step"] == _arrive_step(rec, dt)
        assert rec["latency_seconds"] == pytest.approx(rec["step_seconds"])
    for a, b in zip(decisions, decisions[1:]):
        # the next frame is sent the moment an answer lands, or at the next step if it lands
        # within the step its own frame was sent in (one decision per frame)
        if a["arrive_step"] == a["step"] + 1:
            assert (b["step"], b["sent_offset"]) == (a["arrive_step"], 0.0)
        else:
            assert _sent_at(b, dt) == pytest.approx(_sent_at(a, dt) + a["latency_seconds"])
    assert result["sim_seconds"] == pytest.approx(result["steps"] * dt)


def test_a_slow_measured_flight_sends_each_decision_the_moment_the_last_one_lands(nav,
                                                                                 flight_sim):
    """Decisions made slower than a control period (0.13 s more on the wire) are sent into
    their step, at the time the previous answer arrived, not at the next step boundary."""
    session = DroneSession.open(nav(), "flight8")
    post = session.post_observation
    session.post_observation = lambda body: (time.sleep(0.13), post(body))[1]
    try:
        result = fly(session, 1, seed=0, sim=flight_sim)
    finally:
        session.close()
    dt = flight_sim.dt
    recs = result["per_step"]
    assert result["faults"] == 0 and len(recs) > 3
    assert all(r["latency_seconds"] > 0.13 for r in recs)
    for a, b in zip(recs, recs[1:]):
        assert b["step"] == a["arrive_step"] - 1       # sent within the step before it applies
        assert _sent_at(b, dt) == pytest.approx(_sent_at(a, dt) + a["latency_seconds"])
    assert all(0.0 < r["sent_offset"] < dt for r in recs[1:])


def test_two_decisions_in_flight_overlap_and_each_lands_by_its_fixed_latency(nav, flight_sim):
    sessions = [DroneSession.open(nav(), "flight8") for _ in range(2)]
    try:
        result = fly(sessions, 1, seed=0, sim=flight_sim, latency=Latency(0.35))
    finally:
        for s in sessions:
            s.close()
    recs = sorted(result["per_step"], key=lambda r: r["step"])
    assert result["in_flight"] == 2 and result["faults"] == 0
    assert all(r["arrive_step"] == r["step"] + 4 for r in recs)
    # a new frame at every step while fewer than two are outstanding: steps 0, 1, 4, 5, 8, ...
    assert [r["step"] for r in recs] == [s for s in range(result["steps"]) if s % 4 < 2]
    assert result["max_action_diff"] < 1e-3
    episode = result["per_episode"][0]
    assert episode["plaintext_at_latency_success"] == episode["success"]
    assert result["key_upload_bytes"] == sum(s.upload.upload_bytes for s in sessions)


def test_measured_decisions_in_flight_each_land_by_what_they_took(nav, flight_sim):
    """Decisions made slow (0.25 s more on the wire) overlap, and each lands at the first
    step after the time it measured, while the world moves on between them."""
    sessions = [DroneSession.open(nav(), "flight8") for _ in range(2)]
    for s in sessions:
        post = s.post_observation
        s.post_observation = lambda body, post=post: (time.sleep(0.25), post(body))[1]
    try:
        result = fly(sessions, 1, seed=0, sim=flight_sim)
    finally:
        for s in sessions:
            s.close()
    recs = sorted(result["per_step"], key=lambda r: r["step"])
    dt = flight_sim.dt
    assert result["latency"] == "measured" and result["faults"] == 0
    assert all(r["latency_seconds"] > 0.25 for r in recs)
    for r in recs:
        assert r["arrive_step"] == _arrive_step(r, dt)
    assert any(b["step"] < a["arrive_step"] for a, b in zip(recs, recs[1:]))  # they overlap
    for r in recs:  # never more than two outstanding at the moment one is sent
        now = _sent_at(r, dt) + 1e-9
        assert sum(_sent_at(q, dt) <= now < _sent_at(q, dt) + q["latency_seconds"]
                   for q in recs) <= 2


def test_fly_with_more_decisions_in_flight_than_the_server_allows_says_so(live, tmp_path,
                                                                          enrolled, nav):
    before = nav().health()["sessions"]
    result = CliRunner().invoke(app, ["fly", "--server", live.url, "--model", "flight8",
                                      "--credentials", str(enrolled.paths["D1"]),
                                      "--in-flight", "9", "--json", str(tmp_path / "f.json")])
    assert result.exit_code == 1
    assert "refused session 9 of 9" in " ".join(result.output.split())
    assert nav().health()["sessions"] == before  # the eight it opened are closed again
    assert not (tmp_path / "f.json").exists()


def test_fly_refuses_to_keep_one_secret_key_for_several_sessions(tmp_path, enrolled):
    result = CliRunner().invoke(app, ["fly", "--server", "http://127.0.0.1:1", "--credentials",
                                      str(enrolled.paths["D1"]), "--in-flight", "2",
                                      "--secret-key", str(tmp_path / "sk"),
                                      "--json", str(tmp_path / "f.json")])
    assert result.exit_code == 2 and "--in-flight 1" in " ".join(result.output.split())
    assert not (tmp_path / "sk").exists()


def test_fly_command_writes_the_figures(live, tmp_path, monkeypatch, flight_sim, enrolled):
    import ciphernav.serve.drone.flight as flight

    real = flight.fly
    monkeypatch.setattr(flight, "fly", lambda s, n, seed, **kw: real(
        s, n, seed, sim=flight_sim, **kw))
    out, gif = tmp_path / "fly.json", tmp_path / "fly.gif"
    result = CliRunner().invoke(app, ["fly", "--server", live.url, "--model", "flight8",
                                      "--credentials", str(enrolled.paths["D1"]),
                                      "--episodes", "2", "--json", str(out), "--gif", str(gif),
                                      "--in-flight", "2"])
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    for key in ("success_rate", "median_step_seconds", "p95_step_seconds", "max_action_diff",
                "bytes_up_per_step", "bytes_down_per_step", "key_upload_bytes",
                "key_upload_seconds"):
        assert figures[key] is not None, key
    assert figures["episodes"] == 2 and len(figures["per_episode"]) == 2
    assert figures["in_flight"] == 2
    plain_success = [e["plaintext_success"] for e in figures["per_episode"]]
    assert figures["plaintext_success_rate"] == np.mean(plain_success)
    assert figures["success_gap_vs_plaintext"] == (figures["plaintext_success_rate"]
                                                   - figures["success_rate"])
    assert "episode 2/2" in result.output
    assert figures["max_action_diff"] < 1e-3 and figures["faults"] == 0
    assert figures["provenance"]["commit"] and gif.stat().st_size > 0


def test_a_lockstep_flight_reports_its_latency_as_zero(live, tmp_path, monkeypatch, flight_sim,
                                                       enrolled):
    import ciphernav.serve.drone.flight as flight

    real = flight.fly
    monkeypatch.setattr(flight, "fly", lambda s, n, seed, **kw: real(
        s, n, seed, sim=flight_sim, **kw))
    out = tmp_path / "fly.json"
    result = CliRunner().invoke(app, ["fly", "--server", live.url, "--model", "flight8",
                                      "--credentials", str(enrolled.paths["D1"]),
                                      "--latency", "0", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["median_latency_seconds"] == 0.0
    assert "median latency 0.00 s" in " ".join(result.output.split())


def test_demo_flies_real_camera_frames_encrypted(frame_models_dir, tmp_path):
    console = Console(record=True, width=120)
    result = run_demo(tmp_path / "demo", 0, console, frame_models_dir, threads=1,
                      budget_seconds=0, allow_insecure_params=True)
    text = console.export_text()
    assert "making CKKS keys" in text and "uploading" in text and "t   0.0 s  decision" in text
    assert "encrypted flight (latency measured)" in text and "simulated time / wall" in text
    figures = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert figures["ckks"]["ring_dim"] == 16384 and figures["model"] == "frame"
    assert figures["faults"] == 0 and figures["max_action_diff"] < 1e-3
    assert figures["steps"] == result["steps"] > 0
    assert (tmp_path / "demo" / "demo.gif").stat().st_size > 0


def test_a_spent_time_budget_stops_the_flight(nav, flight_sim):
    session = DroneSession.open(nav(), "flight8")
    result = fly(session, 1, seed=0, sim=flight_sim, time_budget=0.0)
    session.close()
    episode = result["per_episode"][0]
    assert episode["stopped_by_time_budget"] and not episode["success"]
    assert result["steps"] == 0 and result["success_rate"] == 0.0


def test_demo_without_a_shipped_program_says_so_and_flies_the_teacher_in_plaintext(tmp_path):
    with pytest.raises(DemoError, match="no shipped Program"):
        best_model(tmp_path)
    result = CliRunner().invoke(app, ["demo", "--models", str(tmp_path), "--out",
                                      str(tmp_path / "demo")])
    assert result.exit_code == 0, result.output
    assert "no shipped Program" in result.output and "plaintext" in result.output
    assert (tmp_path / "demo" / "demo.gif").stat().st_size > 0


def test_the_default_programs_are_the_fast_plan_student():
    folder = default_models_dir()
    assert best_model(folder) == "student_fhe_plan20"
    program = load_program(folder / "student_fhe_plan20")
    assert program.shapes()[-1] == (40,)  # a plan of 20 commands of 2
