"""The controller: connection, posture from the latest feedback, faults."""

from fastapi import APIRouter

from ..deps import LinkDep
from ..schemas import ControllerModel

router = APIRouter(prefix="/v1/controller", tags=["controller"])


@router.get("", response_model=ControllerModel)
def controller_status(link: LinkDep) -> dict:
    return link.status()
