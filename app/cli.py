"""The ``bodycomp`` command: serve, migrate, create-token (and the core's verbs)."""

from __future__ import annotations

import argparse
import copy
import logging
import sys
from collections.abc import Sequence
from datetime import timedelta

from app.settings import get_settings

# With several workers a keep-alive connection is closed after the response to its first
# request once it is this old (uvicorn's limit_connection_max_age, minus up to 10% jitter), so
# the client reconnects to whichever worker accepts first. The workers share one listening
# socket and whichever wakes first accepts every pending connection: without this, a burst of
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


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from app.db import migrations

    settings = get_settings()
    if args.workers > 1 and settings.database_url.startswith("sqlite"):
        print(
            "error: SQLite serves one process: run one worker, or use PostgreSQL "
            "(DATABASE_URL=postgresql+psycopg://...) for several workers",
            file=sys.stderr,
        )
        return 2
    logging.basicConfig(level=settings.log_level, format="%(message)s")
    if args.migrate:
        migrations.upgrade_head(settings.database_url)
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
    log_config["loggers"]["bodycomp"] = {
        "handlers": ["plain"],
        "level": settings.log_level,
        "propagate": False,
    }
    uvicorn.run(
        "app.main:create_app",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        limit_connection_max_age=connection_max_age(args.workers, args.connection_max_age),
        log_level=settings.log_level.lower(),
        log_config=log_config,
    )
    return 0


def _migrate(_: argparse.Namespace) -> int:
    from app.db import migrations

    migrations.upgrade_head(get_settings().database_url)
    print("database at", ", ".join(sorted(migrations.head_revisions())))
    return 0


def _create_token(args: argparse.Namespace) -> int:
    from app.db import migrations
    from app.db.session import build_engine, build_sessionmaker
    from app.services import auth

    settings = get_settings()
    migrations.upgrade_head(settings.database_url)
    engine = build_engine(settings.database_url)
    lifetime = None if args.expires_in_days is None else timedelta(days=args.expires_in_days)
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


def _add_service_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    serve = sub.add_parser("serve", help="apply migrations, then serve the API with uvicorn")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument(
        "--workers",
        type=int,
        default=1,
        help="worker processes (default 1; more than one needs PostgreSQL)",
    )
    serve.add_argument(
        "--connection-max-age",
        type=int,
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
        help="do not apply migrations first (deployments run `bodycomp migrate` once instead)",
    )
    serve.set_defaults(func=_serve)

    migrate = sub.add_parser("migrate", help="apply database migrations (alembic upgrade head)")
    migrate.set_defaults(func=_migrate)

    token = sub.add_parser(
        "create-token", help="create an admin or clinician (if needed) and print a new token"
    )
    token.add_argument("--role", choices=("admin", "clinician"), required=True)
    token.add_argument("--name", help="principal name (default: the role)")
    token.add_argument("--expires-in-days", type=int, default=None)
    token.set_defaults(func=_create_token)


# core commands


def _demo(args: argparse.Namespace) -> int:
    from app.core.allocation import Allocator
    from app.db import migrations
    from app.db.session import build_engine, build_sessionmaker
    from app.services.demo import create_demo

    settings = get_settings()
    migrations.upgrade_head(settings.database_url)
    engine = build_engine(settings.database_url)
    try:
        with build_sessionmaker(engine)() as session:
            token, subject_id = create_demo(session, Allocator(), days=args.days)
    finally:
        engine.dispose()
    print(f"demo subject {subject_id} with {args.days} simulated days", file=sys.stderr)
    print("clinician token (use as 'Authorization: Bearer <token>'):", file=sys.stderr)
    print(token)
    return 0


def _add_core_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the core's verbs (simulate, forecast, scenarios) and ``demo``."""
    from app.commands import add_core_commands

    add_core_commands(sub)
    demo = sub.add_parser(
        "demo", help="create a demo clinician, its token and a subject with simulated days"
    )
    demo.add_argument("--days", type=int, default=120, help="simulated days (default 120)")
    demo.set_defaults(func=_demo)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bodycomp", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_service_commands(sub)
    _add_core_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    sys.exit(main())
