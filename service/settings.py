"""Service configuration, read from ``ICEDRIFT_*`` environment variables.

Every variable is documented in docs/service.md. Paths default under the current
folder so that ``icedrift serve`` works out of the box; deployments set them.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """One declaration per setting: type, bounds, default and meaning."""

    model_config = SettingsConfigDict(env_prefix="ICEDRIFT_", extra="ignore")

    data_dir: Path = Field(Path("data"), description="Input files; scene paths resolve here and may not leave it.")
    state_dir: Path = Field(Path("state"), description="Service state: database (by default) and run folders.")
    runs_dir: Path | None = Field(None, description="Run folders (default STATE_DIR/runs).")
    database_url: str | None = Field(None, description="SQLAlchemy URL (default sqlite:///STATE_DIR/icedrift.db).")
    api_token: SecretStr | None = Field(None, description="When set, every /v1 call needs 'Authorization: Bearer <token>'.")

    max_workers: int = Field(1, ge=1, le=64, description="Forecasts computed at the same time (worker processes).")
    max_attempts: int = Field(2, ge=1, le=10, description="Tries for a run whose worker process crashes.")
    worker_nice: int = Field(10, ge=0, le=19, description="Nice level of worker processes, so the API keeps the CPU it needs.")
    run_timeout_s: float = Field(6 * 3600.0, gt=0, description="A run still computing after this long is stopped and failed.")
    cancel_grace_s: float = Field(10.0, ge=0, description="Seconds a cancelled worker gets to stop before it is killed.")
    heartbeat_s: float = Field(1.0, gt=0, le=60, description="How often a worker records progress and checks for cancellation.")
    lease_s: float = Field(60.0, gt=0, description="A running job whose heartbeat is older than this is treated as crashed.")
    worker_poll_s: float = Field(0.5, gt=0, le=60, description="How often the pool looks for queued jobs.")
    scheduler_tick_s: float = Field(15.0, gt=0, le=3600, description="How often cron schedules are checked.")
    retention_days: float = Field(14.0, ge=0, description="Finished runs older than this are deleted (0 keeps them forever).")
    retention_check_s: float = Field(3600.0, gt=0, description="How often retention cleanup runs.")

    max_particles: int = Field(200_000, ge=1, description="Largest particle count estimated from bbox area / spacing^2.")
    max_duration_hours: float = Field(240.0, gt=0, description="Longest forecast accepted.")
    max_grid_cells: int = Field(4_000_000, ge=1, description="Largest output grid (lon cells x lat cells).")
    max_steps: int = Field(100_000, ge=1, description="Most dynamics steps (duration / numerics.dt_dynamics).")
    max_output_times: int = Field(2_000, ge=1, description="Most product times (duration / output.interval_hours + 1).")
    max_platforms: int = Field(100, ge=0, description="Most platforms in one scene.")
    max_ensemble_members: int = Field(100, ge=1, le=1000, description="Most members in one ensemble scene.")
    ensemble_workers: int | None = Field(None, ge=1, le=256, description="Process workers of the service's "
                                         "LocalCluster for ensembles (default the CPU count).")
    dask_scheduler: str | None = Field(None, description="tcp://host:port of an existing dask scheduler that runs "
                                       "ensemble members instead of the service's own LocalCluster.")
    max_request_bytes: int = Field(1_000_000, ge=1024, description="Largest request body accepted (413 above).")
    list_limit: int = Field(100, ge=1, le=10_000, description="Default and largest ?limit for GET /v1/forecasts.")

    log_level: str = Field("INFO", description="Logging level: DEBUG, INFO, WARNING, ERROR.")

    @field_validator("log_level")
    @classmethod
    def _known_level(cls, value: str) -> str:
        level = value.upper()
        if level not in {"DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"}:
            raise ValueError(f"must be DEBUG, INFO, WARNING or ERROR, not {value!r}")
        return level

    @field_validator("dask_scheduler")
    @classmethod
    def _scheduler_address(cls, value: str | None) -> str | None:
        if not value:
            return None
        if not value.startswith(("tcp://", "tls://", "ucx://")) or ":" not in value.split("://", 1)[1]:
            raise ValueError("expected a dask scheduler address such as tcp://host:8786")
        return value

    @field_validator("api_token")
    @classmethod
    def _empty_token_is_none(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and not value.get_secret_value():
            return None
        return value

    @field_validator("database_url")
    @classmethod
    def _database_url(cls, value: str | None) -> str | None:
        from sqlalchemy.engine import make_url
        from sqlalchemy.exc import ArgumentError

        if not value:
            return None
        try:
            make_url(value)
        except ArgumentError:
            # the value itself is not repeated: it may hold a password
            raise ValueError("not a database URL; expected for example sqlite:///PATH or "
                             "postgresql+psycopg://user:password@host:5432/icedrift") from None
        return value

    @model_validator(mode="after")
    def _fill_paths(self) -> "Settings":
        self.data_dir = self.data_dir.expanduser().resolve()
        self.state_dir = self.state_dir.expanduser().resolve()
        self.runs_dir = (self.runs_dir or self.state_dir / "runs").expanduser().resolve()
        if not self.database_url:
            self.database_url = f"sqlite:///{self.state_dir / 'icedrift.db'}"
        return self

    def prepare(self) -> None:
        """Create the state and run folders (the data folder must exist already); a folder
        that cannot be made is a UserError naming its variable."""
        from forecast.errors import UserError

        for variable, folder in (("ICEDRIFT_STATE_DIR", self.state_dir), ("ICEDRIFT_RUNS_DIR", self.runs_dir)):
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise UserError(f"{variable}: cannot create '{folder}': {exc.strerror or exc}") from None


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment."""
    return Settings()
