"""Service settings, read from the environment (prefix ``APP_``) with defaults that run locally."""

from __future__ import annotations

import base64
from functools import lru_cache
from typing import Literal

from pydantic import AliasChoices, Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Runtime configuration; build one explicitly in tests, ``get_settings()`` elsewhere."""

    model_config = SettingsConfigDict(env_prefix="APP_", env_file=".env", extra="ignore")

    # The issue names DATABASE_URL without a prefix; APP_DATABASE_URL works too.
    database_url: str = Field(
        default="sqlite:///./bodycomp.db",
        validation_alias=AliasChoices("DATABASE_URL", "APP_DATABASE_URL"),
    )
    database_echo: bool = False
    # PostgreSQL: how long a request waits for the database before it answers 503
    database_connect_timeout_s: int = Field(default=3, ge=1)
    database_statement_timeout_ms: int = Field(default=15_000, ge=1)
    database_lock_timeout_ms: int = Field(default=10_000, ge=1)
    database_tcp_timeout_ms: int = Field(default=4_000, ge=1)
    # PostgreSQL: how long past the statement timeout the client waits for any answer (a
    # statement, a commit, a ping) before it drops the connection and answers 503 (a stalled
    # peer that keeps the TCP connection alive but forwards nothing)
    database_wait_margin_ms: int = Field(default=2_000, ge=1)
    # PostgreSQL reached through a pooler: "transaction" for PgBouncer in transaction mode (no
    # server-side prepared statements, the timeouts sent with each transaction), "none" for a
    # direct connection
    database_pooler: Literal["none", "transaction"] = "none"
    # CPU-heavy requests (forecasts) computed at once per process, and how long one waits for
    # its turn (in the event loop, holding no database session) before it answers 503 with
    # Retry-After: a short wait, so a burst of them sheds load instead of queueing for minutes
    compute_slots: int = Field(default=2, ge=1, le=64)
    compute_wait_s: float = Field(default=5.0, gt=0, le=600)
    max_body_bytes: int = Field(default=1024 * 1024, ge=1)
    # The HTTP server's limits (bodycomp serve in stock uvicorn; decisions 0021 and 0035): the
    # request line and headers together (uvicorn's h11 parser: 400 above), how long an idle
    # kept-alive connection stays open, the time to send the body once the application reads
    # it, the connections one worker serves at once (a request beyond them is answered 503),
    # and how long SIGTERM waits for in-flight requests before it cuts them (the process has
    # gone 5 s later at the latest). The time to send a head is the proxy's (deploy/).
    max_header_bytes: int = Field(default=16 * 1024, ge=1024, le=1024 * 1024)
    keep_alive_s: int = Field(default=5, ge=1, le=600)
    body_timeout_s: float = Field(default=30.0, gt=0, le=3600)
    max_connections: int = Field(default=128, ge=1)
    shutdown_grace_s: int = Field(default=20, ge=0, le=3600)
    cors_origins: list[str] = Field(default_factory=list)
    page_size_max: int = Field(default=100, ge=1)
    # the lifetime of a token created without one (the API and `bodycomp create-token`)
    token_lifetime_days: int = Field(default=365, ge=1, le=3650)
    log_level: str = "INFO"
    # the bearer token GET /metrics needs (a scraper's, not an API token); unset, it is off (404)
    metrics_token: SecretStr | None = Field(default=None, min_length=16)
    # safety limits of every recommendation (decision 0022), passed to the core as plain values
    clinical_floor_kcal: float = Field(default=1200.0, ge=0, le=3000)
    max_weekly_loss_fraction: float = Field(default=0.01, gt=0, le=0.05)
    # advice for a day more than this many days past the latest log is stale: what was last
    # told is held (decision 0033)
    stale_log_days: int = Field(default=7, ge=1, le=365)
    # the site's DXA precision error (RMS-SD of repeat scans, kg) that judges a change between
    # two scans (least significant change = 2.77 x precision; app.core.change, decision on
    # change and LSC); a request may name its own (?fat_precision_kg=, ?lean_precision_kg=)
    dxa_fat_precision_kg: float = Field(default=0.45, gt=0, le=5)
    dxa_lean_precision_kg: float = Field(default=0.55, gt=0, le=5)
    # Webhooks (decision 0041). The key(s) that encrypt the endpoints' signing secrets
    # at rest: a Fernet key (`python -c "from cryptography.fernet import Fernet;
    # print(Fernet.generate_key().decode())"`), or several separated by commas, the first
    # encrypting and every one decrypting (to rotate). Unset: registering an endpoint answers
    # 503 and nothing is sent; every other route is as without webhooks.
    webhook_key: SecretStr | None = None
    # run the delivery worker inside `bodycomp serve` (one thread per worker process; safe with
    # several replicas), as `bodycomp deliver` does on its own
    webhook_worker: bool = False
    # one try's HTTP deadline (connect, send, each wait for the answer); a claimed row's lease,
    # after which another worker takes it again (longer than a try); tries before a delivery
    # is dead; the wait before the second try, doubled after each failure up to the longest
    webhook_timeout_s: float = Field(default=5.0, gt=0, le=60)
    webhook_lease_s: float = Field(default=60.0, gt=0, le=3600)
    webhook_max_attempts: int = Field(default=8, ge=1, le=30)
    webhook_backoff_s: float = Field(default=30.0, gt=0, le=86_400)
    webhook_backoff_max_s: float = Field(default=6 * 3600.0, gt=0, le=7 * 86_400)
    # how often an idle worker looks for due deliveries, and how many it claims at once
    webhook_poll_s: float = Field(default=2.0, gt=0, le=600)
    webhook_batch: int = Field(default=10, ge=1, le=100)

    @field_validator("webhook_key")
    @classmethod
    def _fernet_keys(cls, value: SecretStr | None) -> SecretStr | None:
        """Each comma-separated key is a Fernet key (32 url-safe base64-encoded bytes)."""
        if value is None:
            return None
        keys = [k.strip() for k in value.get_secret_value().split(",") if k.strip()]
        if not keys:
            raise ValueError("names no key")
        for key in keys:
            try:
                raw = base64.urlsafe_b64decode(key.encode("ascii"))
            except (ValueError, UnicodeEncodeError):
                raw = b""
            if len(raw) != 32:
                raise ValueError("each key must be 32 url-safe base64-encoded bytes (a Fernet key)")
        return value

    @model_validator(mode="after")
    def _lease_outlasts_a_try(self) -> Settings:
        if self.webhook_lease_s <= 3 * self.webhook_timeout_s:
            raise ValueError(
                "webhook_lease_s must exceed 3 x webhook_timeout_s (connect, send, answer)"
            )
        return self

    # alert rules, deployment-wide (app.core.alerts; decision 0042): a subject's
    # overrides (PUT /v1/subjects/{id}/alert-rules) are laid over these; the ranges are the
    # core's (RuleSettings)
    alert_no_weigh_in_days: int = Field(default=4, ge=1, le=30)
    alert_no_intake_log_days: int = Field(default=4, ge=1, le=30)
    alert_off_reference_kg: float = Field(default=2.0, ge=0.1, le=50)
    alert_saturated_days: int = Field(default=3, ge=1, le=30)
    alert_safety_limit_days: int = Field(default=3, ge=1, le=30)
    alert_fluid_shift_sd: float = Field(default=3.0, ge=1, le=50)
    alert_fluid_shift_ecf_kg: float = Field(default=1.5, ge=0.2, le=20)
    alert_wrong_person_sd: float = Field(default=8.0, ge=3, le=50)
    alert_low_adherence_level: float = Field(default=0.6, ge=0, le=1)
    alert_low_adherence_days: int = Field(default=7, ge=1, le=30)
    # rules that raise nothing unless a subject's overrides enable them (JSON list of names)
    alert_disabled_rules: list[str] = Field(default_factory=list)


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings, read once."""
    return Settings()
