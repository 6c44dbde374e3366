"""Dependencies of the routes, as ``Annotated[..., Depends(...)]`` (after FastAPI's full-stack template)."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from adhesion.params import Rig
from services.api.hub import Hub
from services.api.settings import ApiSettings

BEARER = HTTPBearer(auto_error=False)


def get_hub(request: Request) -> Hub:
    return request.app.state.hub


def get_settings(request: Request) -> ApiSettings:
    return request.app.state.settings


def get_rig(request: Request) -> Rig:
    if request.app.state.rig is None:
        from adhesion.params import load_rig

        request.app.state.rig = load_rig()
    return request.app.state.rig


HubDep = Annotated[Hub, Depends(get_hub)]
SettingsDep = Annotated[ApiSettings, Depends(get_settings)]
RigDep = Annotated[Rig, Depends(get_rig)]


def authorised(request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]) -> None:
    """The bearer token of the configuration, or 401 (and 401 always when none is configured)."""
    token = request.app.state.token
    challenge = {"WWW-Authenticate": "Bearer"}
    if token is None:
        raise HTTPException(401, "this API has no token configured: nothing may be changed", headers=challenge)
    if credentials is None or not secrets.compare_digest(credentials.credentials.encode(), token.encode()):
        raise HTTPException(401, "a valid bearer token is needed to change state", headers=challenge)


def find_axle(hub: Hub, axle: str, vehicle: str | None) -> tuple[str, str]:
    """(vehicle, axle) of a known axle (live or stored), or 404."""
    known = set(hub.latest) | set(hub.store.axles())
    matches = sorted(k for k in known if k[1] == axle and (vehicle is None or k[0] == vehicle))
    if not matches:
        raise HTTPException(404, f"no axle {axle!r}" + (f" on vehicle {vehicle!r}" if vehicle else ""))
    return matches[0]
