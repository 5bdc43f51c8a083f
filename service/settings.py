"""Service settings: one pydantic-settings class, read from ``TRUNKPLAN_*`` variables."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, SecretStr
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
    plan_store_size: int = Field(256, ge=1)
    pool_size: int = Field(2, ge=1, description="planning worker processes")
    queue_size: int = Field(8, ge=0, description="plans waiting beyond the busy workers before 503")
    retry_after_s: int = Field(2, ge=1)
    warm_up: bool = Field(True, description="warm every planning worker (imports, kernels, the scenes folder's "
                          "checkers) at start-up; GET /v1/health/ready answers 503 until they are warm")


@lru_cache
def get_settings() -> Settings:
    return Settings()
