"""`mail-lfd`: the command line of the service (DESIGN.md fixes the verbs).

Every user mistake ends in one clear message on stderr and exit code 2; an orchestrator that
cannot be reached ends in exit code 3; a run that did not succeed in exit code 1.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from itertools import islice
from pathlib import Path

from rich.console import Console

from orchestrator import __version__
from orchestrator.bus.session import DEFAULT_ENDPOINT

EXIT_FAILED, EXIT_USAGE, EXIT_UNREACHABLE = 1, 2, 3


class UsageError(Exception):
    """A mistake of the user's: printed as it is, exit code 2."""


def _artifacts_default() -> str:
    return os.environ.get("MAIL_ARTIFACTS", "./artifacts")


def _split(values: Sequence[str] | None) -> list[str]:
    return [v for item in values or () for v in item.split(",") if v]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mail-lfd", description="MAIL experiments as a service: YAML in, stages on workers over zenoh, MCAP out.")
    p.add_argument("--version", action="version", version=f"mail-lfd {__version__}")
    p.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING (default INFO, env MAIL_LOG_LEVEL)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def artifacts(sp):
        sp.add_argument("--artifacts", default=_artifacts_default(), help="artifact root: a directory or an fsspec URL (env MAIL_ARTIFACTS)")

    def bus(sp, listen: bool = False):
        sp.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help=f"zenoh endpoint to connect to (default {DEFAULT_ENDPOINT})" if not listen else "zenoh endpoint of other routers")
        if listen:
            sp.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                            help=f"zenoh endpoint to listen on (default {DEFAULT_ENDPOINT}: loopback only)")
        sp.add_argument("--prefix", default="mail", help="key expression prefix (default mail)")
        sp.add_argument("--zenoh-config", default=None, metavar="FILE",
                        help="zenoh JSON5 config file: user/password or TLS authentication, lease timeouts (README: Running across machines)")

    def experiment(sp, selection: bool = True):
        sp.add_argument("file", metavar="FILE", help="experiment YAML")
        sp.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="dotted-key overrides, typed by the schema")
        sp.add_argument("--sweep", action="append", default=[], metavar="KEY=A,B,C", help="run once per value (repeatable: product)")
        if selection:
            sp.add_argument("--only", action="append", default=[], metavar="STAGE[,STAGE]", help="just these stages and what they need")
            sp.add_argument("--force", action="append", default=[], metavar="STAGE", help="recompute this stage even if cached")

    sp = sub.add_parser("run", help="run an experiment here: orchestrator and local workers in one command")
    experiment(sp)
    artifacts(sp)
    sp.add_argument("--workers", type=int, default=None, help="local worker processes (default: number of cores)")
    sp.add_argument("--prefix", default="mail")

    sp = sub.add_parser("serve", help="run the orchestrator (zenoh router) until interrupted")
    artifacts(sp)
    bus(sp, listen=True)
    sp.add_argument("--state-dir", default=None, help="SQLite state directory (default <artifacts>/state)")

    sp = sub.add_parser("worker", help="run a stage worker that leases jobs from the orchestrator")
    bus(sp)
    sp.add_argument("--artifacts", default=os.environ.get("MAIL_ARTIFACTS"), help="artifact root as this host sees it (default: the orchestrator's)")
    sp.add_argument("--kinds", action="append", default=None, metavar="KIND[,KIND]", help="stage kinds to run (default all)")
    sp.add_argument("--slots", type=int, default=1, help="jobs at once (default 1)")
    sp.add_argument("--torch-threads", type=int, default=None, metavar="N",
                    help="torch threads of this worker (default: every core; split the cores between workers on one host)")
    sp.add_argument("--mode", choices=["client", "peer"], default="client")
    sp.add_argument("--connect-wait", type=float, default=None, metavar="SECONDS",
                    help="how long to wait for the orchestrator at start-up before giving up with exit code 3 (default 300)")

    sp = sub.add_parser("submit", help="submit an experiment to a running orchestrator")
    experiment(sp)
    bus(sp)
    sp.add_argument("--wait", action="store_true", help="watch the run(s) until they end")

    for name, text in (("status", "status of one run, or of the latest runs"), ("watch", "live progress of a run"),
                       ("cancel", "cancel a run")):
        sp = sub.add_parser(name, help=text)
        sp.add_argument("run", nargs="?" if name == "status" else None, metavar="RUN")
        bus(sp)
        if name == "status":
            sp.add_argument("--json", action="store_true")
            artifacts(sp)

    sp = sub.add_parser("workers", help="the workers on the bus and what each runs now")
    bus(sp)
    sp.add_argument("--watch", action="store_true", help="keep the table up to date until interrupted")
    sp.add_argument("--interval", type=float, default=1.0, metavar="SECONDS", help="refresh period of --watch")

    sp = sub.add_parser("validate", help="check an experiment file and print the resolved config")
    experiment(sp, selection=False)
    sp.add_argument("--quiet", action="store_true", help="only the verdict")

    sub.add_parser("schema", help="print the JSON Schema of experiment files")

    sp = sub.add_parser("replay", help="summarize, export or re-publish an MCAP trajectory log")
    sp.add_argument("file", metavar="FILE.mcap")
    sp.add_argument("--topics", action="store_true", help="list topics with counts and schemas")
    sp.add_argument("--episode", type=int, default=None, metavar="N", help="print one episode's steps")
    sp.add_argument("--video", default=None, metavar="OUT.mp4", help="write the image topic as a video")
    sp.add_argument("--fps", type=int, default=10)
    sp.add_argument("--publish", action="store_true", help="re-publish on zenoh at the recorded timing")
    sp.add_argument("--speed", type=float, default=1.0, help="playback speed for --publish")
    bus(sp)

    sp = sub.add_parser("report", help="print a run's report; compare several runs (or a sweep's) side by side",
                        description="One run id: print its report.md. Several run ids, a sweep id, or --out: compare "
                                    "the runs in one table and one set of plots (comparison.md, comparison.json, PNGs) "
                                    "written to --out, and print the table.")
    sp.add_argument("runs", nargs="+", metavar="RUN", help="run ids and/or sweep ids")
    sp.add_argument("--out", default=None, metavar="DIR", help="comparison output directory "
                    "(default <artifacts>/reports/<sweep or run id>, or reports/compare-<digest> for several ids)")
    sp.add_argument("--compare", action="store_true", help="write the comparison even for a single run")
    artifacts(sp)
    return p


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    """Overrides may also follow the options (`run exp.yaml --only convert key=value`), which
    argparse alone refuses for a positional list."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        if hasattr(args, "overrides") and all("=" in x and not x.startswith("-") for x in extra):
            args.overrides = [*args.overrides, *extra]
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    import workers.stages.builtin  # noqa: F401  (registers the built-in stage kinds)
    from orchestrator.bus.session import ZenohConfigError
    from orchestrator.client import OrchestratorRefused
    from orchestrator.config import ConfigError
    from orchestrator.logs import setup_logging
    from orchestrator.plan import PlanError
    from orchestrator.store.artifacts import ArtifactError
    from orchestrator.store.state import StateError

    setup_logging(args.log_level or ("WARNING" if args.command in ("run", "validate", "schema", "replay", "status", "report", "workers") else None))
    console = Console(stderr=True)
    try:
        return COMMANDS[args.command](args, console)
    except (ConfigError, PlanError, UsageError, ZenohConfigError, ArtifactError, StateError, OrchestratorRefused) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        console.print("[yellow]interrupted[/yellow]")
        return 130
    except Exception as e:
        from orchestrator.client import OrchestratorUnreachable

        if isinstance(e, OrchestratorUnreachable):
            print(f"error: {e} (is `mail-lfd serve` running, and is --connect right?)", file=sys.stderr)
            return EXIT_UNREACHABLE
        raise


def _resolve(args):
    from orchestrator.config import resolve

    if os.path.isdir(args.file):
        raise UsageError(f"{args.file}: a directory, not an experiment file")
    if not os.path.isfile(args.file):
        raise UsageError(f"{args.file}: no such experiment file")
    return resolve(args.file, overrides=args.overrides, sweeps=args.sweep)


def cmd_run(args, console: Console) -> int:
    from orchestrator.embedded import run_embedded

    resolved = _resolve(args)
    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers must be at least 1")
    return run_embedded(resolved, artifacts=args.artifacts, workers=args.workers, only=_split(args.only),
                        force=_split(args.force), prefix=args.prefix, console=console)


def cmd_serve(args, console: Console) -> int:
    import signal
    import threading

    from orchestrator.service import Orchestrator, OrchestratorSettings

    settings = OrchestratorSettings(artifacts=args.artifacts, state_dir=args.state_dir, listen=args.listen or [DEFAULT_ENDPOINT],
                                    connect=args.connect or [], prefix=args.prefix, zenoh_config=args.zenoh_config)
    done = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: done.set())
    with Orchestrator(settings) as orch:
        console.print(f"orchestrator on {', '.join(settings.listen)}; artifacts {orch.store.root}; state {orch.db.path}")
        done.wait()
    return 0


def cmd_worker(args, console: Console) -> int:
    from workers.runtime import WorkerSettings, worker_main

    kinds = _split(args.kinds) or None
    extra = {} if args.connect_wait is None else {"connect_wait_s": args.connect_wait}
    if args.connect_wait is not None and args.connect_wait < 0:
        raise UsageError("--connect-wait must not be negative")
    settings = WorkerSettings(connect=args.connect or [DEFAULT_ENDPOINT], artifacts=args.artifacts, kinds=kinds,
                              slots=args.slots, mode=args.mode, prefix=args.prefix, zenoh_config=args.zenoh_config,
                              torch_threads=args.torch_threads, **extra)
    try:
        worker_main(settings.model_dump_json())
    except ValueError as e:
        raise UsageError(str(e)) from None
    return 0


def _client(args, wait_s: float = 2.0):
    from orchestrator.bus.session import open_session
    from orchestrator.client import Client

    session = open_session("client", connect=args.connect or [DEFAULT_ENDPOINT], config_file=args.zenoh_config, wait_s=wait_s)
    return session, Client(session, prefix=args.prefix)


def cmd_submit(args, console: Console) -> int:
    _resolve(args)  # the same errors locally, with file and line, before anything is sent
    session, client = _client(args)
    try:
        reply = client.submit(args.file, args.overrides, args.sweep, _split(args.only), _split(args.force))
        if not reply.ok:
            raise UsageError(reply.error)
        print("\n".join(reply.run_ids))
        if args.sweep and reply.sweep_id:
            console.print(f"sweep {reply.sweep_id}")
        if args.wait:
            return _watch(session, client, reply.run_ids, args.prefix, console)
        return 0
    finally:
        session.close()


def _watch(session, client, run_ids, prefix, console) -> int:
    from orchestrator.progress_view import ProgressView, stdout_console, summary_table

    with ProgressView(session, run_ids, prefix=prefix, console=console):
        statuses = client.wait(run_ids)
    stdout_console().print(summary_table(list(statuses.values())))
    return 0 if all(s.status == "succeeded" for s in statuses.values()) else EXIT_FAILED


def cmd_watch(args, console: Console) -> int:
    session, client = _client(args)
    try:
        client.status(args.run)
        return _watch(session, client, [args.run], args.prefix, console)
    finally:
        session.close()


def cmd_status(args, console: Console) -> int:
    from orchestrator.client import OrchestratorUnreachable
    from orchestrator.progress_view import stdout_console, summary_table

    try:
        session, client = _client(args)
    except OrchestratorUnreachable:
        statuses = _local_status(args, console)
    else:
        try:
            client.timeout_s = 3.0
            statuses = [client.status(args.run)] if args.run else client.runs().runs
        except OrchestratorUnreachable:
            statuses = _local_status(args, console)
        finally:
            session.close()
    if args.json:
        print(json.dumps([s.model_dump() for s in statuses], indent=2))
    elif not statuses:
        console.print("no runs")
    else:
        stdout_console().print(summary_table(statuses))
    return 0


def _local_status(args, console: Console):
    """No orchestrator on the bus: read its SQLite state under the local artifact root."""
    from pathlib import Path

    from orchestrator.client import OrchestratorUnreachable
    from orchestrator.scheduler import Scheduler
    from orchestrator.store.artifacts import ArtifactStore
    from orchestrator.store.state import StateDB

    db_path = Path(args.artifacts) / "state" / "orchestrator.sqlite"
    if not db_path.is_file():
        raise OrchestratorUnreachable(f"no orchestrator answered and there is no state database at {db_path}")
    console.print(f"[dim]no orchestrator on the bus; reading {db_path}[/dim]")
    db = StateDB(db_path)
    try:
        sched = Scheduler(db, ArtifactStore(args.artifacts))
        if args.run:
            st = sched.run_status(args.run)
            if st is None:
                raise UsageError(f"no run {args.run} in {db_path}")
            return [st]
        return sched.list_runs().runs
    finally:
        db.close()


def cmd_cancel(args, console: Console) -> int:
    session, client = _client(args)
    try:
        ack = client.cancel(args.run)
    finally:
        session.close()
    (console.print if ack.ok else lambda m: console.print(f"[red]{m}[/red]"))(ack.message)
    return 0 if ack.ok else EXIT_FAILED


def cmd_workers(args, console: Console) -> int:
    import threading

    from orchestrator.progress_view import stdout_console
    from orchestrator.worker_view import watch_workers, workers_table

    if args.interval <= 0:
        raise UsageError(f"--interval must be positive, got {args.interval}")
    session, client = _client(args)
    try:
        if args.watch:
            watch_workers(client, stdout_console(), args.interval, threading.Event())
        else:
            infos = client.workers()
            if infos:
                stdout_console().print(workers_table(infos))
            else:
                console.print("no worker answered")
        return 0
    finally:
        session.close()


def cmd_validate(args, console: Console) -> int:
    from orchestrator.config import dump_resolved
    from orchestrator.plan import make_plan

    resolved = _resolve(args)
    for r in resolved:
        plan = make_plan(r.experiment)
        if not args.quiet:
            if r.point:
                print(f"# sweep point: {json.dumps(r.point)}")
            print(dump_resolved(r.experiment), end="")
            print("# stages: " + " -> ".join(f"{n}@{node.fingerprint[:8]}" for n, node in plan.nodes.items()))
    console.print(f"[green]ok[/green]: {args.file} ({len(resolved)} run(s))")
    return 0


def cmd_schema(args, console: Console) -> int:
    from orchestrator.config import json_schema

    print(json.dumps(json_schema(), indent=2))
    return 0


def cmd_replay(args, console: Console) -> int:
    from orchestrator import replay
    from workers.trajlog import starts_as_mcap

    if os.path.isdir(args.file):
        found = list(islice(Path(args.file).rglob("*.mcap"), 4))  # a few, not a whole artifact root's walk
        logs = sorted(str(p.relative_to(args.file)) for p in found[:3])
        hint = f" (it holds {', '.join(logs)}{', ...' if len(found) > 3 else ''})" if logs else ""
        raise UsageError(f"{args.file} is a directory: give one MCAP file{hint}")
    if not os.path.isfile(args.file):
        raise UsageError(f"{args.file}: no such file")
    if not starts_as_mcap(args.file):
        raise UsageError(f"{args.file} is not an MCAP file (it does not start with MCAP's magic bytes)")
    if args.publish and not args.speed > 0:  # before connecting to anything
        raise UsageError(f"--speed must be above 0, got {args.speed}")
    try:
        if args.video:
            frames = replay.export_video(args.file, args.video, episode=args.episode, fps=args.fps)
            console.print(f"wrote {frames} frames to {args.video}")
        elif args.episode is not None:
            print(replay.episode_table(args.file, args.episode))
        elif args.publish:
            session, _ = _client(args)
            try:
                n = replay.publish(args.file, lambda k, b, e: session.put(k, b, encoding=e), prefix=args.prefix, speed=args.speed)
            finally:
                session.close()
            console.print(f"published {n} messages")
        else:
            summary = replay.summarize(args.file)
            print(replay.format_topics(summary) if args.topics else replay.format_summary(summary))
    except (ValueError, KeyError, IndexError) as e:
        message = e.args[0] if isinstance(e, KeyError) and e.args else str(e)  # str() of a KeyError quotes it
        raise UsageError(message if str(args.file) in message else f"{args.file}: {message}") from None
    return 0


def cmd_report(args, console: Console) -> int:
    from orchestrator.compare import CompareError, expand_ids, write_comparison
    from orchestrator.store.artifacts import ArtifactStore, run_key

    store = ArtifactStore(args.artifacts)
    try:
        run_ids = expand_ids(store, args.runs)
    except CompareError as e:
        raise UsageError(str(e)) from None
    if len(run_ids) == 1 and args.runs == run_ids and not (args.out or args.compare):
        text = store.read_file(run_key(run_ids[0]), "report.md")  # an ArtifactError is told by main
        if text is None:
            raise UsageError(f"no report for run {run_ids[0]} under {args.artifacts}")
        print(text.decode())
        return 0
    try:
        directory, comp = write_comparison(store, args.runs, args.out)
    except CompareError as e:
        raise UsageError(str(e)) from None
    print((directory / "comparison.md").read_text())
    console.print(f"comparison of {len(comp.runs)} run(s): {directory}")
    return 0


COMMANDS = {
    "run": cmd_run, "serve": cmd_serve, "worker": cmd_worker, "submit": cmd_submit, "status": cmd_status,
    "watch": cmd_watch, "cancel": cmd_cancel, "workers": cmd_workers, "validate": cmd_validate, "schema": cmd_schema,
    "replay": cmd_replay, "report": cmd_report,
}

if __name__ == "__main__":
    sys.exit(main())
