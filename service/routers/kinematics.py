"""Closed-form kinematics over HTTP: thin wrappers of :mod:`kinematics`."""

from __future__ import annotations

from fastapi import APIRouter, Response
from pydantic import ValidationError
from trunkplan import kinematics
from trunkplan.formats import InputError

from ..schemas import (
    EndpointsRequest,
    EndpointsResponse,
    ForwardRequest,
    ForwardResponse,
    InverseRequest,
    SectionModel,
    SectionsResponse,
)

router = APIRouter(prefix="/v1/kinematics", tags=["kinematics"])
PROBLEMS = {422: {"description": "invalid input or unreachable point (problem+json)"}}


def _sections(secs, field: str) -> list[SectionModel]:
    """The answer's sections; ones beyond the API's documented ranges are the request's fault, not a 500."""
    try:
        return [SectionModel(s=float(x.s), kappa=float(x.kappa), phi=float(x.phi)) for x in secs]
    except ValidationError:
        raise InputError("request", field, "the sections through these points are beyond the API's ranges "
                         "(s <= 1000 m, kappa <= 1e6 1/m)") from None


@router.post("/forward", response_model=ForwardResponse, responses=PROBLEMS)
def forward(req: ForwardRequest) -> ForwardResponse:
    """Forward kinematics of n sections: boundaries, frames, tip and a sampled backbone."""
    secs = [kinematics.Section(x.s, x.kappa, x.phi) for x in req.sections]
    f = kinematics.forward(secs, req.dead_lengths, req.points_per_section)
    return ForwardResponse(
        tip=f.tip.tolist(), bending_ends=f.bending_ends.tolist(), boundaries=f.boundaries.tolist(),
        frames=f.frames.tolist(), backbone=f.backbone.tolist(), backbone_section=f.backbone_section.tolist(),
    )


@router.post("/inverse", response_model=SectionsResponse, responses=PROBLEMS)
def inverse(req: InverseRequest) -> SectionsResponse:
    """Sections through given endpoints (paper §III; ``boundaries`` per ARCHITECTURE.md §3)."""
    secs = kinematics.sections_from_endpoints(req.endpoints, req.dead_lengths, req.convention, req.phi_hints)
    return SectionsResponse(sections=_sections(secs, "endpoints"))


@router.post("/endpoints", response_model=EndpointsResponse, responses=PROBLEMS)
async def endpoints(req: EndpointsRequest) -> Response:
    """Section boundaries from the redundancy (paper §IV), eq. (4) bounds, and the fitted sections."""
    # async: the closed form takes microseconds, less than the thread-pool hop of a sync route; the
    # request is validated (pydantic), so the kinematics' own input checks are skipped, and the
    # response model, built and validated here, is written out directly (not validated twice)
    lo, hi = kinematics.r1_bounds(req.tip, req.links)
    sol = kinematics.solve(req.tip, req.links, req.r1, req.theta1, req.theta2, req.dead_lengths, check=False)
    out = EndpointsResponse(endpoints=sol.endpoints.tolist(), r1_bounds=[lo, hi],
                            sections=_sections(sol.sections, "tip"))
    return Response(out.model_dump_json(), media_type="application/json")
