"""The controller: connection, posture from the latest feedback, faults."""

from fastapi import APIRouter, Request

from ..schemas import ControllerModel

router = APIRouter(prefix="/v1/controller", tags=["controller"])


@router.get("", response_model=ControllerModel)
def controller_status(request: Request) -> dict:
    return request.app.state.link.status()
