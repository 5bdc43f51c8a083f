"""Bearer-token guard for routes that command hardware."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .deps import get_app_settings
from .errors import Problem
from .settings import Settings

bearer = HTTPBearer(auto_error=False, description="required when TRUNKPLAN_API_TOKEN is set")


def require_token(
    settings: Annotated[Settings, Depends(get_app_settings)],
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> None:
    if settings.api_token is None:
        return
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise Problem(401, "UNAUTHORIZED", "Authorization: a bearer token is required to command hardware",
                      field="Authorization", headers={"WWW-Authenticate": "Bearer"})
    if not hmac.compare_digest(credentials.credentials.encode(), settings.api_token.get_secret_value().encode()):
        raise Problem(403, "FORBIDDEN", "Authorization: the bearer token is not valid", field="Authorization")
