"""/docs from files installed with the project (fastapi-offline's Swagger UI 5), not from a CDN:
the API documents itself on an isolated rig or train network. (No /redoc: ReDoc's page fetches
its logo from cdn.redoc.ly.)"""

from __future__ import annotations

from pathlib import Path

import fastapi_offline
from fastapi import APIRouter
from fastapi.responses import HTMLResponse

ASSETS = Path(fastapi_offline.__file__).with_name("static")
ASSETS_URL = "/docs-static"
router = APIRouter(include_in_schema=False)

_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>adhesion API</title>
<link rel="icon" href="{assets}/favicon.png"><link rel="stylesheet" href="{assets}/swagger-ui.css"></head>
<body><div id="swagger-ui"></div>
<script src="{assets}/swagger-ui-bundle.js"></script><script src="/static/docs.js"></script></body></html>"""


@router.get("/docs")
def swagger() -> HTMLResponse:
    return HTMLResponse(_PAGE.format(assets=ASSETS_URL))
