"""Zenoh user/password authentication of the bus, for real (loopback; no namespaces needed):
the orchestrator's router requires credentials (zenoh's `transport/auth/usrpwd/dictionary_file`,
through `serve --zenoh-config FILE`); a worker with them (`user`/`password` in its own config
file) registers and runs the job; a worker without them, or with a wrong password, never reaches
the orchestrator: it exits with a clear error after its `--connect-wait`, the orchestrator never
sees it, and the job stays queued meanwhile. A submitter without credentials is refused too."""

from __future__ import annotations

import json
import secrets
import subprocess
import textwrap
import time

from orchestrator.bus.session import OrchestratorUnreachable, free_tcp_endpoint, open_session
from orchestrator.client import Client

from tests.service import cmdline
from tests.service.harness import wait_for


def usrpwd(**fields) -> dict:
    return {"transport": {"auth": {"usrpwd": fields}}}


def test_only_a_worker_with_the_credentials_registers_and_leases(tmp_path):
    password = secrets.token_urlsafe(16)
    users = tmp_path / "users.txt"
    users.write_text(f"worker:{password}\nother:{secrets.token_urlsafe(16)}\n")
    users.chmod(0o600)
    router_conf = cmdline.write_json5(tmp_path / "router.json5", usrpwd(dictionary_file=str(users)))
    good_conf = cmdline.write_json5(tmp_path / "worker.json5", usrpwd(user="worker", password=password))
    wrong_conf = cmdline.write_json5(tmp_path / "wrong.json5", usrpwd(user="worker", password=password + "x"))
    endpoint = free_tcp_endpoint()
    artifacts = tmp_path / "artifacts"
    exp = tmp_path / "exp.yaml"
    exp.write_text(textwrap.dedent("""
        name: auth
        stages:
          count: {kind: svctest_count, items: 2, per_shard: 1}
          total: {kind: svctest_total}
        """))
    log = {n: tmp_path / f"{n}.log" for n in ("orch", "none", "wrong", "good")}
    procs = []
    try:
        orch = cmdline.spawn(cmdline.command("serve", "--listen", endpoint, "--artifacts", artifacts, "--zenoh-config", router_conf),
                             log["orch"])
        procs.append(orch)
        wait_for(lambda: "orchestrator listening" in cmdline.text(log["orch"]) or orch.poll() is not None, 20,
                 what="the orchestrator listening")
        assert orch.poll() is None, cmdline.text(log["orch"])

        # one with them submits
        with open_session("client", connect=[endpoint], config_file=good_conf, wait_s=10) as session:
            reply = Client(session, timeout_s=10).submit(str(exp))
        assert reply.ok, reply.error
        (run_id,) = reply.run_ids

        # workers without credentials, or with a wrong password: refused, exit 3 after their wait;
        # a submitter without credentials cannot even open a session (all at once, to save time)
        t0 = time.monotonic()
        nocred = subprocess.Popen(cmdline.command("submit", exp, "--connect", endpoint), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, cwd=cmdline.REPO, env=cmdline.env())
        procs.append(nocred)
        bad = {
            "none": cmdline.spawn(cmdline.command("worker", "--connect", endpoint, "--artifacts", artifacts, "--connect-wait", 3),
                                  log["none"]),
            "wrong": cmdline.spawn(cmdline.command("worker", "--connect", endpoint, "--artifacts", artifacts, "--connect-wait", 3,
                                                   "--zenoh-config", wrong_conf), log["wrong"]),
        }
        procs += bad.values()
        for name, p in bad.items():
            assert p.wait(30) == 3, cmdline.text(log[name])
        refused_s = time.monotonic() - t0
        _, err = nocred.communicate(timeout=30)
        assert nocred.returncode == 3, err
        assert "cannot reach" in err and "--zenoh-config" in err
        assert "cannot reach" in cmdline.text(log["none"]) and "--zenoh-config" in cmdline.text(log["none"])
        assert "refused this session's credentials (user 'worker'" in cmdline.text(log["wrong"])
        assert password not in cmdline.text(log["wrong"])  # never the secret in a message
        # the orchestrator never saw them, and the run's jobs are still waiting
        assert " joined" not in cmdline.text(log["orch"])
        assert cmdline.db_rows(artifacts, "SELECT COUNT(*) FROM attempts") == [(0,)]
        assert cmdline.run_status(artifacts, run_id) == "running"
        assert {s for (s,) in cmdline.db_rows(artifacts, "SELECT status FROM jobs")} <= {"pending", "waiting"}  # none leased

        # the worker with the credentials registers and runs the whole run
        good = cmdline.spawn(cmdline.command("worker", "--connect", endpoint, "--artifacts", artifacts, "--connect-wait", 20,
                                             "--zenoh-config", good_conf), log["good"])
        procs.append(good)
        wait_for(lambda: cmdline.run_status(artifacts, run_id) in ("succeeded", "failed", "cancelled"), 30,
                 what="the run ending once an authenticated worker is there")
        rep = json.loads((artifacts / "runs" / run_id / "report.json").read_text())
        assert rep["status"] == "succeeded"
        assert rep["stages"]["total"]["metrics"]["total"] == 1
        workers = {w for (w,) in cmdline.db_rows(artifacts, "SELECT DISTINCT worker_id FROM attempts")}
        assert len(workers) == 1 and f"-{good.pid}-" in workers.pop()
        assert cmdline.text(log["orch"]).count(" joined") == 1
        print(f"\nauth: unauthenticated workers refused and exited after {refused_s:.1f} s (--connect-wait 3)")
    finally:
        cmdline.stop(procs)


def test_a_wrong_password_is_refused_in_process_and_a_bad_config_file_at_once(tmp_path):
    """The same refusal through the Python API; a config file zenoh rejects fails without waiting."""
    users = tmp_path / "users.txt"
    users.write_text("alice:right\n")
    endpoint = free_tcp_endpoint()
    router = open_session("router", listen=[endpoint],
                          config_file=cmdline.write_json5(tmp_path / "r.json5", usrpwd(dictionary_file=str(users))))
    try:
        ok = open_session("client", connect=[endpoint], wait_s=5,
                          config_file=cmdline.write_json5(tmp_path / "ok.json5", usrpwd(user="alice", password="right")))
        ok.close()
        wrong = cmdline.write_json5(tmp_path / "wrong.json5", usrpwd(user="alice", password="wrong"))
        t0 = time.monotonic()
        try:
            open_session("client", connect=[endpoint], config_file=wrong, wait_s=1).close()
        except OrchestratorUnreachable as e:
            assert "credentials" in str(e) and "wrong" not in str(e).replace(str(wrong), "")
        else:
            raise AssertionError("a session with a wrong password opened")
        assert time.monotonic() - t0 < 5
    finally:
        router.close()
    typo = tmp_path / "typo.json5"
    typo.write_text('{transport: {auth: {usrpwd: {usr: "alice"}}}}')
    t0 = time.monotonic()
    r = subprocess.run(cmdline.command("worker", "--connect", endpoint, "--zenoh-config", typo, "--connect-wait", 30),
                       capture_output=True, text=True, cwd=cmdline.REPO, env=cmdline.env(), timeout=30)
    assert r.returncode == 2 and "zenoh config" in r.stderr and "unknown field `usr`" in r.stderr, r.stderr
    assert time.monotonic() - t0 < 20  # not the 30 s wait
