"""The service across hosts, for real: three hosts made of network namespaces on this machine
(tests/service/netns.py), the orchestrator (`serve --listen tcp/10.99.0.1:7447`) on one, a
worker (`worker --connect ...`) on each of the two others, the artifact root a directory all of
them see (as an NFS mount would be), submissions with `submit --connect` from a worker host.
Then one worker host's link is cut mid-job: its job is leased again to the other, and the run
completes. Needs root and iproute2; skipped with the reason otherwise."""

from __future__ import annotations

import json
import textwrap
import time

import pytest

from tests.service import cmdline
from tests.service.harness import wait_for
from tests.service.netns import Hosts, unavailable_reason

_REASON = unavailable_reason()
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"no network namespaces: {_REASON}")

LEASE_MS = 2000  # zenoh link lease of every session here (zenoh's default is 10 s)
JOB_S = 8.0  # seconds the job whose host is cut off takes


@pytest.fixture
def hosts():
    h = Hosts(3)
    yield h
    h.close()


def experiment(tmp_path, name: str, items: int, per_shard: int, seconds_per_item: float, offset: int) -> str:
    path = tmp_path / f"{name}.yaml"
    path.write_text(textwrap.dedent(f"""
        name: {name}
        stages:
          count: {{kind: svctest_count, items: {items}, per_shard: {per_shard}, seconds_per_item: {seconds_per_item}, offset: {offset}}}
          total: {{kind: svctest_total}}
        """))
    return str(path)


def test_workers_on_other_hosts_run_a_job_and_take_over_a_cut_off_hosts_job(tmp_path, hosts):
    artifacts = tmp_path / "artifacts"  # the shared artifact root: one path every host sees
    zconf = cmdline.write_json5(tmp_path / "zenoh.json5", cmdline.lease_config(LEASE_MS))
    endpoint = f"tcp/{hosts.address(0)}:7447"
    logs = {name: tmp_path / f"{name}.log" for name in ("orch", "w1", "w2", "submit1", "submit2")}
    env = cmdline.env()
    procs = []
    try:
        orch = hosts.popen(0, cmdline.command("serve", "--listen", endpoint, "--artifacts", artifacts, "--zenoh-config", zconf),
                           logs["orch"], cwd=cmdline.REPO, env=env)
        procs.append(orch)
        workers = {}
        for i in (1, 2):
            workers[i] = hosts.popen(i, cmdline.command("worker", "--connect", endpoint, "--artifacts", artifacts,
                                                        "--zenoh-config", zconf, "--connect-wait", 30),
                                     logs[f"w{i}"], cwd=cmdline.REPO, env=env)
            procs.append(workers[i])
        host_of = {}  # worker pid -> host index

        def joined():
            text = cmdline.text(logs["orch"])
            return text.count(" joined") >= 2

        wait_for(joined, 25, interval=0.1, what="both workers (on hosts 1 and 2) joining the orchestrator on host 0")
        for i, p in workers.items():
            assert p.poll() is None, cmdline.text(logs[f"w{i}"])
            host_of[p.pid] = i

        def host(worker_id: str) -> int:
            (i,) = [i for pid, i in host_of.items() if f"-{pid}-" in worker_id]
            return i

        # 1. a run that completes, with shards on both worker hosts; submitted from host 1
        t0 = time.monotonic()
        sub = hosts.run_capture(1, cmdline.command("submit", experiment(tmp_path, "first", 4, 1, 0.3, 0), "--connect", endpoint,
                                                   "--zenoh-config", zconf, "--wait"), logs["submit1"], env=env, timeout=30)
        first_s = time.monotonic() - t0
        assert sub.returncode == 0, cmdline.text(logs["submit1"]) + cmdline.text(logs["orch"])
        run1 = sub.stdout.split()[0]  # run ids first, then the summary table
        rep = json.loads((artifacts / "runs" / run1 / "report.json").read_text())
        assert rep["status"] == "succeeded"
        assert rep["stages"]["total"]["metrics"]["total"] == sum(i * i for i in range(4))
        assert {host(w) for (_, _, w, s, _, _) in cmdline.stage_attempts(artifacts, run1, "count") if s == "succeeded"} == {1, 2}

        # 2. one job; cut the link of the host that runs it, mid-job (the job is long so that the
        # cut lands inside it even when a loaded machine notices it running late)
        sub = hosts.run_capture(2, cmdline.command("submit", experiment(tmp_path, "second", 1, 1, JOB_S, 3), "--connect", endpoint,
                                                   "--zenoh-config", zconf), logs["submit2"], env=env, timeout=20)
        assert sub.returncode == 0, cmdline.text(logs["submit2"])
        run2 = sub.stdout.split()[0]

        def running():
            rows = [r for r in cmdline.stage_attempts(artifacts, run2, "count") if r[3] == "running"]
            return rows[0] if rows else None

        job_id, _, first_worker, _, leased_at, _ = wait_for(running, 15, what="the job of the second run running")
        cut_host = host(first_worker)
        other_host = 3 - cut_host
        time.sleep(0.5)
        t_cut = time.time()
        hosts.cut(cut_host)
        assert t_cut - leased_at < JOB_S, f"the cut came {t_cut - leased_at:.1f} s into a {JOB_S} s job: after it ended"

        def taken_over():
            rows = [r for r in cmdline.stage_attempts(artifacts, run2, "count") if r[0] == job_id]
            return rows if len(rows) >= 2 else None

        rows = wait_for(taken_over, 20, interval=0.05, what="the cut-off host's job leased again")
        assert workers[cut_host].poll() is None, "the cut-off worker must still be running: its link was cut, not the process"
        lost, again = rows[0], rows[1]
        assert lost[2] == first_worker and lost[3] == "lost"
        assert host(again[2]) == other_host
        detected_s, released_s = lost[5] - t_cut, again[4] - t_cut
        wait_for(lambda: cmdline.run_status(artifacts, run2) in ("succeeded", "failed", "cancelled"), 30, what="the second run ending")
        done_s = time.time() - t_cut
        rep = json.loads((artifacts / "runs" / run2 / "report.json").read_text())
        assert rep["status"] == "succeeded", rep
        assert rep["stages"]["count"]["metrics"] == {"n": 1, "sum": 9}
        assert rep["stages"]["total"]["metrics"]["total"] == 9
        final = cmdline.stage_attempts(artifacts, run2, "count")
        assert [host(w) for (j, _, w, s, _, _) in final if j == job_id and s == "succeeded"] == [other_host]
        assert 0 < detected_s < 3 * LEASE_MS / 1000, f"loss noticed {detected_s:.1f} s after the cut"
        print(f"\nacross hosts: first run {first_s:.1f} s; cut host {cut_host} {t_cut - leased_at:.1f} s into its job; "
              f"loss noticed after {detected_s:.2f} s, job leased again to host {other_host} after {released_s:.2f} s, "
              f"run done {done_s:.1f} s after the cut (zenoh lease {LEASE_MS} ms)")
    finally:
        cmdline.stop(procs)
