"""Closed-form kinematics over HTTP: thin wrappers of :mod:`kinematics`."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.routing import APIRoute
from pydantic import ValidationError
from pydantic_core import to_json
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
#: SectionModel's ranges (schemas: Length, Curvature, Finite), checked on the hot route without a model
MAX_S, MAX_KAPPA, MAX_PHI = 1e3, 1e6, 1e6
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


async def endpoints(req: EndpointsRequest) -> Response:
    """Section boundaries from the redundancy (paper §IV), eq. (4) bounds, and the fitted sections."""
    # the hot route (ARCHITECTURE.md §8): async, because the closed form takes microseconds, less than
    # the thread-pool hop of a sync route; the request is validated (pydantic), so the kinematics' own
    # input checks (numpy conversions, most of its cost) are skipped; the answer is checked against the
    # response schema's ranges with plain comparisons and serialized by pydantic-core, not built as a response
    # model and validated field by field (EndpointsResponse stays the documented schema, tests compare)
    tip, links = req.tip, req.links
    lo, hi = kinematics.r1_bounds(tip, links, check=False)
    sol = kinematics.solve(tip, links, req.r1, req.theta1, req.theta2, req.dead_lengths, check=False)
    sections = []
    for x in sol.sections:
        s, kappa, phi = float(x.s), float(x.kappa), float(x.phi)
        if not (0.0 <= s <= MAX_S and 0.0 <= kappa <= MAX_KAPPA and -MAX_PHI <= phi <= MAX_PHI):
            _sections(sol.sections, "tip")  # raises the InputError naming the ranges
        sections.append({"s": s, "kappa": kappa, "phi": phi})
    body = to_json({"endpoints": sol.endpoints.tolist(), "r1_bounds": [lo, hi], "sections": sections})
    return Response(body, media_type="application/json")


class ValidatedFromJSON(APIRoute):
    """An APIRoute whose body model pydantic-core validates straight from the request's bytes
    (``model_validate_json``) when the body is ``application/json`` and valid, then calls the endpoint:
    FastAPI's ``json.loads``, validation of the objects and dependency solving cost ~40 µs a request,
    more than the closed form. Anything else, another content type or a body that does not validate,
    takes the route's standard handler (the body is cached on the request), so every error is FastAPI's
    own (and our problem document of it) and the documented request schema is the route's; a test
    compares the two on valid and invalid bodies. Only for a route with one body parameter and no
    dependencies, whose endpoint is a coroutine."""

    def get_route_handler(self):
        standard = super().get_route_handler()
        (param,) = self.dependant.body_params
        if self.dependant.dependencies or self.dependant.query_params or self.dependant.path_params:
            raise TypeError(f"{self.path}: ValidatedFromJSON takes routes with one body parameter only")
        model, name, endpoint = param.field_info.annotation, param.name, self.endpoint

        async def handler(request: Request) -> Response:
            if request.headers.get("content-type") == "application/json":
                try:
                    req = model.model_validate_json(await request.body())
                except ValidationError:
                    return await standard(request)
                return await endpoint(**{name: req})
            return await standard(request)

        return handler


def add_hot_routes(app, route_class: type[APIRoute] = ValidatedFromJSON) -> None:
    """``POST /v1/kinematics/endpoints`` as a route of the app itself, ahead of the included routers,
    its body validated from the JSON bytes (:class:`ValidatedFromJSON`).

    FastAPI matches an included router's routes twice (the router, then its route), ~17 µs a request;
    the path, the documented request and response schemas, the tag and the errors are the same as
    the router's routes'."""
    app.router.add_api_route(router.prefix + "/endpoints", endpoints, methods=["POST"],
                             response_model=EndpointsResponse, responses=PROBLEMS, tags=router.tags,
                             summary="Endpoints", route_class_override=route_class)
