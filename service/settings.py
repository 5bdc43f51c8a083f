"""Service settings: one pydantic-settings class, read from ``TRUNKPLAN_*`` variables."""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from trunkplan import locations


def _default_scenes_dir() -> Path:
    return locations.scenes_dir()


class Settings(BaseSettings):
    """Every knob of the service. Environment: ``TRUNKPLAN_<NAME>`` (e.g. TRUNKPLAN_API_TOKEN)."""

    model_config = SettingsConfigDict(env_prefix="TRUNKPLAN_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    scenes_dir: Path = Field(default_factory=_default_scenes_dir)
    api_token: SecretStr | None = Field(None, description="bearer token required to command hardware")
    controller: str | None = Field(None, description="tcp://HOST:PORT; unset: embedded simulated controller")
    robot: str = Field("octarm-vi", description="the robot the controller drives (a name in the robots folder)")
    max_body_bytes: int = Field(5 * 1024 * 1024, ge=1024)
    max_time_limit: float = Field(30.0, gt=0)
    data_dir: Path | None = Field(None, description="folder of the SQLite store (default: the per-user data "
                                  "folder, trunkplan.locations.data_dir())")
    database_url: SecretStr | None = Field(None, description="postgresql://USER:PASSWORD@HOST:PORT/DB (or "
                                           "sqlite:///FILE) instead of the SQLite file in data_dir")
    plan_max_age_s: float | None = Field(None, gt=0, description="retention: plans older than this expire (410)")
    plan_max_count: int | None = Field(None, ge=1, description="retention: keep at most this many plans")
    execution_max_age_s: float | None = Field(None, gt=0, description="retention: ended executions older than "
                                              "this are deleted with their logs")
    execution_max_count: int | None = Field(None, ge=1, description="retention: keep at most this many executions")
    retention_sweep_s: float = Field(10.0, ge=0, description="retention: apply the limits at most this often "
                                     "(when plans are stored)")
    lease_ttl_s: float = Field(10.0, gt=0.5, le=300, description="controller lease: renewed every ttl/3; a dead "
                               "owner's lease is taken over after at most this long")
    public_url: str | None = Field(None, description="where this process answers (named in a 409 from another "
                                   "process sharing the database); default http://HOST:PORT")

    @property
    def address(self) -> str:
        return self.public_url or f"http://{self.host}:{self.port}"
    pool_size: int = Field(2, ge=1, description="planning worker processes")
    queue_size: int = Field(8, ge=0, description="plans waiting beyond the busy workers before 503")
    retry_after_s: int = Field(2, ge=1)
    planner: Literal["local", "ray"] = Field("local", description="where plans run: local worker processes "
                                             "or actors on a Ray cluster")
    ray_address: str = Field("auto", description="the Ray cluster with --planner ray: auto (RAY_ADDRESS or the "
                             "local head), HOST:PORT (its GCS) or ray://HOST:PORT (Ray Client)")
    ray_actors: int | None = Field(None, ge=1, description="planner actors (default: one per cluster CPU)")

    @field_validator("ray_address")
    @classmethod
    def _ray_address(cls, v: str) -> str:
        if v != "auto" and not _RAY_ADDRESS.fullmatch(v):
            raise ValueError(f"ray_address: {v!r} is not auto, HOST:PORT or ray://HOST:PORT")
        return v


_RAY_ADDRESS = re.compile(r"(ray://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.-]+):[0-9]{1,5}")


@lru_cache
def get_settings() -> Settings:
    return Settings()
