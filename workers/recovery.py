"""The sweep for lost jobs: a job whose heartbeat stopped (its worker died and the broker did not give
its message back, as with the embedded SQLAlchemy broker; or its message was never sent) is sent again.
Runs from the beat every ``recover_interval`` seconds. Sending a job twice is harmless: a worker runs a
job id once (see ``workers.jobs``)."""

from __future__ import annotations

import logging

from .app import app
from .jobs import get_store, worker_settings
from .submit import KINDS, enqueue

log = logging.getLogger(__name__)


@app.task(name="mocaplabel.recover_jobs", ignore_result=True)
def recover_jobs(older_than: float | None = None) -> dict:
    store = get_store()
    s = worker_settings()
    sent = []
    if older_than:  # one threshold for both, as asked
        stale = store.jobs.claim_stale(older_than)
    else:
        stale = store.jobs.claim_stale(s.job_stale_after, queued_older_than=s.job_queued_resend_after)
    for job in stale:
        if job.kind in KINDS:
            enqueue(job.kind, job.id, app=app)
            sent.append(job.id)
            log.warning("job %s (%s) had no sign of life: sent again", job.id, job.kind)
    return {"sent": sent}
