"""The audit log, for admins: who (key name, clinic) did what to which model or trial, and when."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query
from fastapi.concurrency import run_in_threadpool

from ..deps import BackendDep, require_admin
from ..problems import PROBLEM_RESPONSES
from ..schemas import AuditEntryOut

router = APIRouter(prefix="/v1/audit", tags=["audit"], dependencies=[Depends(require_admin)])


@router.get(
    "",
    response_model=list[AuditEntryOut],
    summary="Audit log entries, newest first (admin)",
    description="Filter by `action` prefix (`trial.`, `model.promote` …), `clinic` or `target`; page "
    "with `before_id` (the smallest id of the previous page).",
    responses={c: PROBLEM_RESPONSES[c] for c in (401, 403, 422)},
)
async def list_audit(
    backend: BackendDep,
    action: Annotated[str | None, Query(max_length=64, pattern=r"^[a-z][a-z0-9_.]*$")] = None,
    clinic: Annotated[str | None, Query(max_length=64, pattern=r"^[a-z0-9][a-z0-9_.-]*$")] = None,
    target: Annotated[str | None, Query(max_length=160)] = None,
    before_id: Annotated[int | None, Query(ge=1, le=2**62)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[AuditEntryOut]:
    entries = await run_in_threadpool(
        backend.store.audit.list,
        action=action,
        clinic=clinic,
        target=target,
        before_id=before_id,
        limit=limit,
    )
    return [AuditEntryOut(**e.to_dict()) for e in entries]
