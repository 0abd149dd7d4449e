"""The ``bodycomp`` command: serve, migrate, create-token (and the core's verbs)."""

from __future__ import annotations

import argparse
import contextlib
import copy
import logging
import sys
import uuid
from collections.abc import Callable, Iterator, Sequence
from datetime import UTC, date, datetime, timedelta
from importlib import metadata
from pathlib import Path
from typing import Any, NoReturn

from pydantic import ValidationError

from app.settings import Settings, get_settings

DESCRIPTION = "bodycomp: serve the API, migrate its database, create tokens, run the core's models."
# app.services.demo.DEMO_DAYS (not imported here: that loads the core and the database layer)
DEMO_DAYS = 120
DEMO_DAYS_MAX = 3650
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")

# With several workers a keep-alive connection is closed after the response to its first
# request once it is this old (uvicorn's limit_connection_max_age, minus up to 10% jitter), so
# the client reconnects to whichever worker accepts first. The workers share one listening
# socket and whichever is scheduled first accepts every pending connection: without this, a burst of
# persistent connections (a proxy's pool) could stay split 15/1 between two workers for as
# long as it lasted. Not shorter: a request on a new connection also waits for a busy worker
# to accept it, and at 1 s that put 40 ms on SQLite's p99 (decision 0009).
CONNECTION_MAX_AGE_S = 30


def connection_max_age(workers: int, requested: int | None) -> int | None:
    """The connection age limit for ``workers`` worker processes: ``requested`` if given (0:
    none), else CONNECTION_MAX_AGE_S with several workers and none with one."""
    if requested is None:
        requested = CONNECTION_MAX_AGE_S if workers > 1 else 0
    return requested or None


class CliError(Exception):
    """An ordinary mistake (a bad setting, an unreachable database): one ``error:`` line, exit 2."""


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends ``(default: X)`` to an option's help unless the help already says its default,
    the option is a flag, or it has no default value (its help then says what happens)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """argparse with every option's default in its help and a mistake as one ``error:`` line.

    Subcommands get this class too (argparse builds them with the parent's class).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def bounded_int(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``low..high`` (no upper end if ``high`` is None)."""
    expected = f"an integer >= {low}" if high is None else f"an integer from {low} to {high}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
        return value

    return parse


def principal_name(text: str) -> str:
    """An argparse ``type``: a principal's name under the API's rule (one line of 1 to 200
    characters, no control characters)."""
    from pydantic import TypeAdapter

    from app.schemas.token import Name

    try:
        return TypeAdapter(Name).validate_python(text.strip())
    except ValidationError as exc:
        raise argparse.ArgumentTypeError(exc.errors()[0]["msg"]) from None


def _settings() -> Settings:
    """The settings, with the mistakes a service command would trip over later as CliError."""
    try:
        settings = get_settings()
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors()
        )
        raise CliError(f"invalid setting: {problems}") from None
    if settings.log_level.upper() not in LOG_LEVELS:
        raise CliError(
            f"APP_LOG_LEVEL must be one of {', '.join(LOG_LEVELS)}, got {settings.log_level!r}"
        )
    scheme = settings.database_url.partition("://")[0]
    if scheme in ("postgres", "postgresql"):
        raise CliError(
            f"DATABASE_URL starts with {scheme}://, which names no installed driver: "
            "use postgresql+psycopg://USER:PASSWORD@HOST:PORT/DATABASE"
        )
    return settings


@contextlib.contextmanager
def _database(url: str) -> Iterator[None]:
    """Turns a DATABASE_URL that is no URL, or a database that cannot be opened or reached
    (sqlalchemy's OperationalError), into a CliError naming it without its password."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError, NoSuchModuleError, OperationalError

    try:
        parsed = make_url(url)
        parsed.get_dialect()
    except (ArgumentError, NoSuchModuleError) as exc:
        raise CliError(f"DATABASE_URL is not a database URL SQLAlchemy can use: {exc}") from None
    try:
        yield
    except OperationalError as exc:
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig is not None else str(exc)
        shown = parsed.render_as_string(hide_password=True)
        raise CliError(f"cannot use the database at {shown}: {reason}") from None


def _check_connection(url: str) -> None:
    """Opens and closes one connection (serve --no-migrate: fail here, not in each worker)."""
    from sqlalchemy import create_engine, pool

    from app.db.session import create_private_sqlite_file

    create_private_sqlite_file(url)
    engine = create_engine(url, poolclass=pool.NullPool)
    try:
        with engine.connect():
            pass
    finally:
        engine.dispose()


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from app.db import migrations

    settings = _settings()
    if args.workers > 1 and settings.database_url.startswith("sqlite"):
        raise CliError(
            "SQLite serves one process: run one worker, or use PostgreSQL "
            "(DATABASE_URL=postgresql+psycopg://...) for several workers"
        )
    log_level = settings.log_level.upper()
    logging.basicConfig(level=log_level, format="%(message)s")
    with _database(settings.database_url):
        if args.migrate:
            migrations.upgrade_head(settings.database_url)
        else:
            _check_connection(settings.database_url)
    # /readyz compares the database with the migrations; that check is not news
    logging.getLogger("alembic.runtime.migration").setLevel(logging.WARNING)
    # The request log is configured through uvicorn's logging config, which every worker
    # process applies (basicConfig above reaches the supervisor only).
    log_config = copy.deepcopy(uvicorn.config.LOGGING_CONFIG)
    log_config["formatters"]["plain"] = {"format": "%(message)s"}
    log_config["handlers"]["plain"] = {
        "class": "logging.StreamHandler",
        "formatter": "plain",
        "stream": "ext://sys.stderr",
    }
    # every line escapes its control characters: a request cannot forge one (app.logs)
    log_config["filters"] = {"escape": {"()": "app.logs.EscapeControlCharacters"}}
    for handler in log_config["handlers"].values():
        handler["filters"] = ["escape"]
    log_config["loggers"]["bodycomp"] = {
        "handlers": ["plain"],
        "level": log_level,
        "propagate": False,
    }
    # Stock uvicorn with its own settings for the limits it offers (decision 0035): the h11
    # parser refuses a request line and headers over max_header_bytes (400), an idle kept-alive
    # connection closes after keep_alive_s, a request beyond max_connections on a worker gets
    # 503, and SIGTERM gives in-flight requests shutdown_grace_s. What uvicorn does not bound
    # (the time to send a head, slow clients) is the proxy's in front (deploy/haproxy.cfg).
    # app.server's factory bounds the stop and ties the workers to their supervisor; the
    # application writes the one access line per request (uvicorn's, which records query
    # strings, is off).
    uvicorn.run(
        "app.server:create_served_app",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        http="h11",
        h11_max_incomplete_event_size=settings.max_header_bytes,
        timeout_keep_alive=settings.keep_alive_s,
        limit_concurrency=settings.max_connections,
        limit_connection_max_age=connection_max_age(args.workers, args.connection_max_age),
        timeout_graceful_shutdown=settings.shutdown_grace_s,
        access_log=False,
        log_level=log_level.lower(),
        log_config=log_config,
    )
    return 0


def _migrate(_: argparse.Namespace) -> int:
    from app.db import migrations

    url = _settings().database_url
    with _database(url):
        migrations.upgrade_head(url)
    print("database at", ", ".join(sorted(migrations.head_revisions())))
    return 0


def _create_token(args: argparse.Namespace) -> int:
    from app.db import migrations
    from app.db.session import build_engine, build_sessionmaker
    from app.services import auth

    settings = _settings()
    url = settings.database_url
    lifetime = timedelta(days=args.expires_in_days or settings.token_lifetime_days)
    with _database(url):
        migrations.upgrade_head(url)
        engine = build_engine(url)
        try:
            with build_sessionmaker(engine)() as session:
                principal, secret = auth.create_token(
                    session, args.role, args.name or args.role, lifetime
                )
        finally:
            engine.dispose()
    print(f"{principal.role} {principal.name} ({principal.id})", file=sys.stderr)
    print(secret)
    return 0


def _deliver(args: argparse.Namespace) -> int:
    import signal
    import threading

    from app.db import migrations
    from app.db.session import build_engine, build_sessionmaker
    from app.services import delivery, webhooks

    settings = _settings()
    crypt = webhooks.cipher(settings.webhook_key)
    if crypt is None:
        raise CliError("APP_WEBHOOK_KEY is unset: no endpoint's secret can be read to sign")
    logging.basicConfig(level=settings.log_level.upper(), format="%(message)s")
    url = settings.database_url
    with _database(url):
        if args.migrate:
            migrations.upgrade_head(url)
        engine = build_engine(url, pool_size=2, max_overflow=0)
        deliverer = delivery.Deliverer(
            build_sessionmaker(engine), crypt, delivery.Policy.of(settings)
        )
        try:
            if args.once:
                sent = 0
                while claimed := deliverer.round():
                    sent += claimed
                print(f"webhooks: {sent} tried", file=sys.stderr)
                return 0
            stop = threading.Event()
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: stop.set())
            print("webhooks: delivering (SIGTERM or Ctrl-C stops)", file=sys.stderr, flush=True)
            deliverer.run(stop)
        finally:
            deliverer.close()
            engine.dispose()
    return 0


def _since(text: str) -> datetime:
    """An argparse ``type``: a date (midnight UTC) or a timestamp with a zone offset."""
    try:
        if len(text) == 10:
            day = date.fromisoformat(text)
            return datetime(day.year, day.month, day.day, tzinfo=UTC)
        parsed = datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a date YYYY-MM-DD or a timestamp with its offset, got {text!r}"
        ) from None
    if parsed.tzinfo is None:
        raise argparse.ArgumentTypeError(f"a timestamp needs its offset (e.g. Z), got {text!r}")
    return parsed.astimezone(UTC)


def _kcal(text: str) -> float:
    """An argparse ``type``: a finite number of kcal, 0 or more."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def _subject_ids(path: Path) -> tuple[uuid.UUID, ...]:
    """The subject ids of a file, one a line (blank lines and ``#`` comments ignored)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CliError(f"cannot read the subjects file {path}: {exc.strerror}") from None
    ids = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            ids.append(uuid.UUID(line))
        except ValueError:
            raise CliError(f"{path}, line {number}: not a subject id: {line[:60]!r}") from None
    return tuple(ids)


def _reestimate(args: argparse.Namespace) -> int:
    import json

    from app.db import migrations
    from app.services import reestimation

    settings = _settings()
    url = settings.database_url
    if args.subjects is not None:
        selection = reestimation.Selection("subjects", subject_ids=_subject_ids(args.subjects))
    elif args.since is not None:
        selection = reestimation.Selection("since", since=args.since, force=args.force)
    else:
        selection = reestimation.Selection("all", force=args.force)
    options = reestimation.Options(dry_run=args.dry_run, threshold_kcal=args.threshold_kcal)
    with _database(url):
        migrations.upgrade_head(url)
        summary = reestimation.run(
            url, selection, options, workers=args.workers, report=args.report,
            progress=_progress("reestimate", "subject", every_s=0.5),
        )  # fmt: skip
    print(file=sys.stderr)
    line = summary.as_line()
    print(json.dumps({k: v for k, v in line.items() if k not in ("kind", "review")}))
    verb = "would move" if args.dry_run else "moved"
    print(f"advice {verb} more than {args.threshold_kcal:g} kcal for {len(summary.review)} "
          f"subject(s), listed in {args.report}", file=sys.stderr)  # fmt: skip
    return 1 if summary.statuses.get("failed") else 0


def _alerts_sweep(_: argparse.Namespace) -> int:
    import json

    from app.db import migrations
    from app.db.session import build_engine, build_sessionmaker
    from app.services import alerts

    settings = _settings()
    url = settings.database_url
    with _database(url):
        migrations.upgrade_head(url)
        engine = build_engine(url)
        try:
            with build_sessionmaker(engine)() as session:
                counts = alerts.sweep(session, settings, progress=_sweep_progress())
        finally:
            engine.dispose()
    print(file=sys.stderr)
    print(json.dumps(counts))
    return 0


def _sweep_progress() -> Callable[[int, int], None]:
    import time

    shown = [0.0]

    def show(done: int, _: int) -> None:
        now = time.perf_counter()
        if now - shown[0] >= 0.5:
            shown[0] = now
            print(f"\ralerts-sweep: subject {done}", end="", file=sys.stderr, flush=True)

    return show


def _add_alerts_sweep(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sweep = sub.add_parser(
        "alerts-sweep",
        help="evaluate every subject's alert rules for what time alone sets off (no weigh-in "
        "or intake log for N days), each subject in its own write transaction",
        description="Raises and resolves alerts as a write would, for every live subject, "
        "under the subject's lock. Idempotent: run it as often as wanted (daily at least, "
        "e.g. from cron or a scheduler), from several replicas at once if convenient; an "
        "episode is stored once. Prints the counts as one JSON line.",
    )
    sweep.set_defaults(func=_alerts_sweep)


def _add_reestimate(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from app.services.reestimation import DEFAULT_THRESHOLD_KCAL

    reestimate = sub.add_parser(
        "reestimate",
        help="replay stored subjects from their baselines after a model or parameter change, "
        "each in its own write transaction (safe while the API serves), and report how far "
        "each one's latest fat estimate and next advice moved",
        description="Replays each selected subject from its baseline in the write transaction "
        "a day write takes and stores its estimates stamped with the current model version. "
        "A subject whose every stored row the current version made is skipped, so a rerun "
        "after a kill resumes where it stopped (--force replays them too). Subjects without "
        "stored estimates (nothing logged) are skipped. Exit status 1 when a subject failed "
        "(it stays stale: the next run replays it).",
    )
    which = reestimate.add_mutually_exclusive_group(required=True)
    which.add_argument(
        "--all",
        action="store_true",
        help="every live subject whose stored estimates the current model version did not all make",
    )
    which.add_argument(
        "--since",
        type=_since,
        metavar="DATE",
        help="those of --all with a day log written or a measurement added at or after DATE "
        "(YYYY-MM-DD: midnight UTC; or an ISO timestamp with its offset): the subjects "
        "active since then (no default: one of --all, --since, --subjects is required)",
    )
    which.add_argument(
        "--subjects",
        type=Path,
        metavar="FILE",
        help="the subjects whose ids FILE lists, one a line (# comments), replayed whatever "
        "version made their rows (no default)",
    )
    reestimate.add_argument(
        "--force",
        action="store_true",
        help="with --all or --since, replay subjects the current version made too (a "
        "parameter change that kept the model version); a rerun then starts over",
    )
    reestimate.add_argument(
        "--workers",
        type=bounded_int(1, 64),
        default=1,
        metavar="N",
        help="worker processes, each taking subjects in turn with one database connection",
    )
    reestimate.add_argument(
        "--dry-run",
        action="store_true",
        help="compute the report and store nothing (each subject's transaction rolled "
        "back): review it before the model goes live",
    )
    reestimate.add_argument(
        "--report",
        type=Path,
        default=Path("reestimate.jsonl"),
        metavar="PATH",
        help="JSON lines appended (file created 0600): one per subject with its latest fat "
        "estimate and next advice before and after, then a summary line listing the "
        "subjects to review",
    )
    reestimate.add_argument(
        "--threshold-kcal",
        type=_kcal,
        default=DEFAULT_THRESHOLD_KCAL,
        metavar="KCAL",
        help="a subject whose next advised intake moves more than this is listed for review",
    )
    reestimate.set_defaults(func=_reestimate)


def _add_service_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    serve = sub.add_parser("serve", help="apply migrations, then serve the API with uvicorn")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on")
    serve.add_argument("--port", type=bounded_int(1, 65535), default=8000, help="TCP port")
    serve.add_argument(
        "--workers",
        type=bounded_int(1),
        default=1,
        help="uvicorn worker processes; more than one needs PostgreSQL",
    )
    serve.add_argument(
        "--connection-max-age",
        type=bounded_int(0),
        default=None,
        metavar="SECONDS",
        help=f"close a keep-alive connection after its first response once it is this old, so "
        f"clients spread over the workers again (default {CONNECTION_MAX_AGE_S} with several "
        "workers, off with one; 0 turns it off)",
    )
    serve.add_argument(
        "--no-migrate",
        dest="migrate",
        action="store_false",
        help="only check that the database answers; do not apply migrations first "
        "(deployments run 'bodycomp migrate' once instead)",
    )
    serve.set_defaults(func=_serve)

    migrate = sub.add_parser("migrate", help="apply database migrations (alembic upgrade head)")
    migrate.set_defaults(func=_migrate)

    deliver = sub.add_parser(
        "deliver",
        help="send the webhook deliveries that are due, signed, retried with backoff, until "
        "stopped (several may run at once, beside or inside 'bodycomp serve')",
        description="Claims due webhook deliveries with a lease (APP_WEBHOOK_LEASE_S), sends "
        "them signed (Standard Webhooks) and records the outcome: a 2xx delivers, anything "
        "else is retried after APP_WEBHOOK_BACKOFF_S doubled per try and dead after "
        "APP_WEBHOOK_MAX_ATTEMPTS. Needs APP_WEBHOOK_KEY.",
    )
    deliver.add_argument("--once", action="store_true", help="send what is due now, then exit")
    deliver.add_argument(
        "--no-migrate",
        dest="migrate",
        action="store_false",
        help="do not apply migrations first",
    )
    deliver.set_defaults(func=_deliver)

    token = sub.add_parser(
        "create-token", help="create an admin or clinician (if needed) and print a new token"
    )
    token.add_argument(
        "--role", choices=("admin", "clinician"), required=True, help="the principal's role"
    )
    token.add_argument("--name", type=principal_name, help="principal name (default: the role)")
    token.add_argument(
        "--expires-in-days",
        type=bounded_int(1),
        default=None,
        metavar="DAYS",
        help="token lifetime (default: APP_TOKEN_LIFETIME_DAYS, 365 unless set)",
    )
    token.set_defaults(func=_create_token)
    _add_reestimate(sub)
    _add_alerts_sweep(sub)


# core commands


def _demo(args: argparse.Namespace) -> int:
    from app.core.allocation import Allocator
    from app.db import migrations
    from app.db.session import build_engine, build_sessionmaker
    from app.services.demo import create_demo

    settings = _settings()
    url = settings.database_url
    lifetime = timedelta(days=settings.token_lifetime_days)
    with _database(url):
        migrations.upgrade_head(url)
        print(f"demo: simulating and storing {args.days} days ...", file=sys.stderr, flush=True)
        engine = build_engine(url)
        try:
            with build_sessionmaker(engine)() as session:
                token, subject_id = create_demo(
                    session, Allocator(), days=args.days, token_lifetime=lifetime
                )
        finally:
            engine.dispose()
    print(f"demo subject {subject_id} with {args.days} simulated days", file=sys.stderr)
    print("clinician token (use as 'Authorization: Bearer <token>'):", file=sys.stderr)
    print(token)
    return 0


def _progress(
    label: str, unit: str = "patient", every_s: float = 0.0
) -> Callable[[int, int], None]:
    """A progress line on stderr: ``unit``s done, time spent and an estimate of what is left,
    redrawn at most every ``every_s`` seconds (and at the end)."""
    import time

    started = time.perf_counter()
    shown = [0.0]

    def show(done: int, total: int) -> None:
        now = time.perf_counter()
        if done < total and now - shown[0] < every_s:
            return
        shown[0] = now
        spent = now - started
        left = spent / done * (total - done) if done else float("nan")
        print(f"\r{label}: {unit} {done}/{total}, {spent:.0f} s, about {left:.0f} s left ",
              end="", file=sys.stderr, flush=True)  # fmt: skip

    return show


def _validate(args: argparse.Namespace) -> int:
    import json
    import time

    from app.commands import figure_writer
    from app.core import population
    from app.services import population as service_population

    if args.generator == "out-of-sample":
        return _validate_out_of_sample(args)
    if args.cadence != "daily":
        raise CliError("--cadence weekly is for the out-of-sample generator")
    plants: list[population.PlantName] = ["paper", "hall"] if args.plant == "both" else [args.plant]
    patients = population.draw(args.population, args.seed)
    out = args.out or Path("runs") / "population"
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[str, Any] = {}
    summaries: dict[str, dict[str, Any]] = {}
    for plant in plants:
        started = time.perf_counter()
        progress = _progress(f"{plant} plant")
        runs[plant] = service_population.run(patients, plant, args.days, progress)
        summaries[plant] = service_population.summary(runs[plant])
        summaries[plant]["seconds"] = round(time.perf_counter() - started, 1)
        print(file=sys.stderr)
    (out / "metrics.json").write_text(json.dumps(summaries, indent=2) + "\n")
    # the out-of-sample report's figures on this population too, to set beside it
    detailed: dict[str, dict[str, Any]] = {
        p: service_population.summary_out_of_sample(runs[p]) for p in plants
    }
    (out / "detailed.json").write_text(json.dumps(detailed, indent=2) + "\n")
    text = service_population.summary_text_out_of_sample(detailed, out)
    (out / "detailed.txt").write_text(text.replace(" arm,", " plant (baseline DXA),") + "\n")
    if not args.no_plots and (write := figure_writer("write_population_figures")) is not None:
        write(runs, summaries, out)
    print(service_population.summary_text(summaries, out))
    return 0


def _validate_out_of_sample(args: argparse.Namespace) -> int:
    """The out-of-sample generator's patients (app.core.outsample) in both arms."""
    import dataclasses
    import json
    import time

    from app.commands import figure_writer
    from app.core import outsample
    from app.core.outsample_figures import FIGURES
    from app.services import population as service_population

    patients = outsample.draw(args.population, args.seed)
    out = args.out or Path("runs") / "out-of-sample"
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[str, Any] = {}
    summaries: dict[str, dict[str, Any]] = {}
    for arm in outsample.ARMS:
        started = time.perf_counter()
        progress = _progress(f"{arm} arm")
        runs[arm] = service_population.run_out_of_sample(patients, arm, args.days, progress,
                                                         args.cadence)  # fmt: skip
        summaries[arm] = service_population.summary_out_of_sample(runs[arm])
        summaries[arm]["seconds"] = round(time.perf_counter() - started, 1)
        print(file=sys.stderr)
    doc = {
        "generator": "out-of-sample",
        "seed": args.seed,
        "arms": summaries,
        "figures": dataclasses.asdict(FIGURES),
    }
    (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    if not args.no_plots and (write := figure_writer("write_out_of_sample_figures")) is not None:
        write(runs, summaries, out)
    print(service_population.summary_text_out_of_sample(summaries, out))
    return 0


def _add_core_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the core's verbs (simulate, forecast, scenarios) and ``demo``."""
    from app.commands import add_core_commands

    add_core_commands(sub)
    demo = sub.add_parser(
        "demo", help="create a demo clinician, its token and a subject with simulated days"
    )
    demo.add_argument(
        "--days",
        type=bounded_int(1, DEMO_DAYS_MAX),
        default=DEMO_DAYS,
        help=f"simulated days, 1 to {DEMO_DAYS_MAX}",
    )
    demo.set_defaults(func=_demo)

    validate = sub.add_parser(
        "validate",
        help="live a synthetic population through the service's use cases (a temporary "
        "SQLite database) and report the estimator's and the advice's figures",
    )
    validate.add_argument("--population", type=bounded_int(1, 1000), required=True,
                          metavar="N", help="patients to draw")  # fmt: skip
    validate.add_argument("--generator", choices=("in-sample", "out-of-sample"),
                          default="in-sample",
                          help="in-sample: the population the estimator was tuned on; "
                          "out-of-sample: Hall-model patients from published figures, in a "
                          "DXA-anchored and an anthropometric arm")  # fmt: skip
    validate.add_argument("--plant", choices=("paper", "hall", "both"), default="both",
                          help="the simulated people's physiology (in-sample; the "
                          "out-of-sample generator is Hall's model)")  # fmt: skip
    validate.add_argument("--days", type=bounded_int(91, 720), default=180, help="days lived")
    validate.add_argument("--seed", type=int, default=0, help="the population's seed")
    validate.add_argument("--cadence", choices=("daily", "weekly"), default="daily",
                          help="the plans' advice: daily, or weekly check-ins "
                          "(out-of-sample generator)")  # fmt: skip
    validate.add_argument("--out", type=Path, default=None,
                          help="output folder (default runs/population or "
                          "runs/out-of-sample)")  # fmt: skip
    validate.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    validate.set_defaults(func=_validate)


def _version() -> str:
    try:
        return metadata.version("bodycomp")
    except metadata.PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = _Parser(prog="bodycomp", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"bodycomp {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_service_commands(sub)
    _add_core_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        result: int = args.func(args)
    except CliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return result


if __name__ == "__main__":
    sys.exit(main())
