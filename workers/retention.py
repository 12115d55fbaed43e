"""The retention sweep (beat, every ``retention_interval`` seconds when ``retention_days`` > 0): erase
trials older than the retention period with their jobs, audit-logged (``models_store.retention``)."""

from __future__ import annotations

from models_store import retention

from .app import app
from .jobs import get_store, worker_settings


@app.task(name="mocaplabel.purge_trials", ignore_result=True)
def purge_trials(older_than_days: float | None = None) -> dict:
    days = worker_settings().retention_days if older_than_days is None else older_than_days
    return retention.purge(get_store(), days)
