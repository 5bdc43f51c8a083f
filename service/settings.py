"""Service settings: one pydantic-settings class, read from ``TRUNKPLAN_*`` variables."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from trunkplan import locations


def _default_scenes_dir() -> Path:
    return locations.scenes_dir()


MIN_TOKEN = 16  #: characters of a token, at least
MAX_WORKERS = 64  #: planning worker processes, at most (each holds ~150 MiB warm)


class Settings(BaseSettings):
    """Every knob of the service. Environment: ``TRUNKPLAN_<NAME>`` (e.g. TRUNKPLAN_API_TOKEN)."""

    model_config = SettingsConfigDict(env_prefix="TRUNKPLAN_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    #: addresses of reverse proxies whose X-Forwarded-For names the client (comma-separated, or "*");
    #: None: the header is ignored and the client is the connection's peer. The per-client back-off
    #: and rate limits, and the log, use this client: trusting the header from anyone else would let
    #: any caller choose its own address
    forwarded_allow_ips: str | None = Field(None, max_length=1000)
    scenes_dir: Path = Field(default_factory=_default_scenes_dir)
    api_token: SecretStr | None = Field(None, description="operator token: every write and every execution")
    plan_token: SecretStr | None = Field(None, description="read/plan-only token (optional)")
    open_planning: bool = Field(True, description="planning without a token (loopback only; `serve` sets it)")
    controller: str | None = Field(None, description="tcp://HOST:PORT; unset: embedded simulated controller")
    simulator: Literal["thread", "process"] = Field("thread", description="where the embedded simulated "
                                                    "controller runs: a thread of this process, or a process of "
                                                    "its own (`serve` picks process)")
    robot: str = Field("octarm-vi", description="the robot the controller drives (a name in the robots folder)")
    max_body_bytes: int = Field(5 * 1024 * 1024, ge=1024, le=1024 * 1024 * 1024)
    streaming_body_bytes: int = Field(64 * 1024, ge=1024, le=5 * 1024 * 1024, description="while the controller "
                                      "streams, a larger body waits for it to end (its parsing would stall the "
                                      "stream; README, 'Hardware first')")
    max_time_limit: float = Field(30.0, gt=0, le=300.0, description="a plan's time_limit, at most [s] (scene files "
                                  "allow 300)")
    data_dir: Path | None = Field(None, description="folder of the SQLite store (default: the per-user data "
                                  "folder, trunkplan.locations.data_dir())")

    @field_validator("data_dir", mode="before")
    @classmethod
    def _data_dir(cls, v):
        if isinstance(v, str) and not v.strip():  # TRUNKPLAN_DATA_DIR= is unset, as for every command
            return None
        return v
    database_url: SecretStr | None = Field(None, description="postgresql://USER:PASSWORD@HOST:PORT/DB (or "
                                           "sqlite:///FILE) instead of the SQLite file in data_dir")
    plan_max_age_s: float | None = Field(None, gt=0, le=1e10,
                                         description="retention: plans older than this expire (410)")
    plan_max_count: int | None = Field(None, ge=1, le=10**9, description="retention: keep at most this many plans")
    execution_max_age_s: float | None = Field(None, gt=0, le=1e10, description="retention: ended executions older than "
                                              "this are deleted with their logs")
    execution_max_count: int | None = Field(None, ge=1, le=10**9,
                                            description="retention: keep at most this many executions")
    retention_sweep_s: float = Field(10.0, ge=0, le=86400.0,
                                     description="retention: apply the limits this often, in the "
                                                 "background (and after a plan is stored, at most this often)")
    lease_ttl_s: float = Field(10.0, gt=0.5, le=300, description="controller lease: renewed every ttl/3; a dead "
                               "owner's lease is taken over after at most this long")
    public_url: str | None = Field(None, max_length=300, description="where this process answers (named in a 409 "
                                   "from another process sharing the database); default http://HOST:PORT")

    @field_validator("public_url")
    @classmethod
    def _a_url(cls, v: str | None) -> str | None:
        from urllib.parse import urlsplit

        if v is not None and not v.strip():
            return None  # set but empty (a compose file's unset variable): the default, as before
        if v is not None:
            try:
                parts = urlsplit(v)
                ok = parts.scheme in ("http", "https") and bool(parts.hostname) and parts.port != 0
            except ValueError:  # a port that is no number
                ok = False
            if not ok or any(c.isspace() for c in v):
                raise ValueError(f"expected http://HOST[:PORT] or https://HOST[:PORT] (a client is sent there), "
                                 f"got {v[:40]!r}")
        return v

    @property
    def address(self) -> str:
        return self.public_url or f"http://{self.host}:{self.port}"
    pool_size: int = Field(2, ge=1, le=MAX_WORKERS, description="planning worker processes")
    queue_size: int = Field(8, ge=0, le=10000, description="plans waiting beyond the busy workers before 503")
    retry_after_s: int = Field(2, ge=1, le=3600)
    planner: Literal["local", "ray"] = Field("local", description="where plans run: local worker processes "
                                             "or actors on a Ray cluster")
    ray_address: str = Field("auto", description="the Ray cluster with --planner ray: auto (RAY_ADDRESS or the "
                             "local head), HOST:PORT (its GCS) or ray://HOST:PORT (Ray Client)")
    ray_actors: int | None = Field(None, ge=1, le=10000, description="planner actors (default: one per cluster CPU)")

    @field_validator("controller")
    @classmethod
    def _controller(cls, v: str | None) -> str | None:
        if v is not None:  # the check controller_from_url makes, before anything is started
            from trunkplan.hardware.controller import check_url

            check_url(v)
        return v

    @field_validator("ray_address")
    @classmethod
    def _ray_address(cls, v: str) -> str:
        from trunkplan.cluster.sweep import RAY_ADDRESS  # (imports no Ray)

        if v != "auto" and not RAY_ADDRESS.fullmatch(v):
            raise ValueError(f"ray_address: {v!r} is not auto, HOST:PORT or ray://HOST:PORT")
        return v

    plan_rate_per_s: float = Field(5.0, gt=0, le=1e6, description="POST /v1/plans per client and second (sustained)")
    plan_burst: int = Field(30, ge=1, le=10**6, description="POST /v1/plans per client in a burst")
    auth_failures: int = Field(5, ge=1, le=10**6,
                               description="wrong or missing tokens from one client in 60 s before back-off")
    worker_memory_mb: int = Field(4096, ge=512, le=1024 * 1024,
                                  description="address-space limit of a planning worker (RLIMIT_AS); "
                                  "a worker does not start within 384 MB")
    plan_grace_s: float = Field(10.0, gt=0, le=600.0,
                                description="a plan running this long past its time limit is killed")
    warm_up: bool = Field(True, description="warm every planning worker (imports, kernels, the scenes folder's "
                          "checkers) at start-up; GET /v1/health/ready answers 503 until they are warm")

    @field_validator("api_token", "plan_token")
    @classmethod
    def _strong(cls, v: SecretStr | None, info) -> SecretStr | None:
        if v is None:
            return v
        secret = v.get_secret_value()
        if not secret.strip():
            raise ValueError(f"{info.field_name}: empty or blank; unset it or use at least {MIN_TOKEN} characters")
        if len(secret) < MIN_TOKEN or secret != secret.strip():
            raise ValueError(f"{info.field_name}: too short or padded with blanks; use at least {MIN_TOKEN} "
                             "characters (e.g. `python -c 'import secrets; print(secrets.token_urlsafe())'`)")
        return v

    @property
    def planning_guarded(self) -> bool:
        """Planning needs a token: a plan token is set, or planning is not open (non-loopback)."""
        return self.plan_token is not None or (not self.open_planning and self.api_token is not None)




@lru_cache
def get_settings() -> Settings:
    return Settings()
