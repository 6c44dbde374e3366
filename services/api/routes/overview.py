"""The overview page (static, no build step) and its configuration."""

from __future__ import annotations

import pathlib

from fastapi import APIRouter
from fastapi.responses import FileResponse

from services.api.deps import SettingsDep
from services.api.settings import STALE_AFTER

STATIC = pathlib.Path(__file__).parents[1] / "static"  # (fastapi.Path is the path parameter)
router = APIRouter(include_in_schema=False)


@router.get("/")
def overview() -> FileResponse:
    return FileResponse(STATIC / "index.html")


@router.get("/overview/config")
def overview_config(settings: SettingsDep) -> dict:
    return {"rerun_url": settings.rerun_url, "stale_after": STALE_AFTER}
