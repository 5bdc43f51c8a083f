"""The baseline of ``trunkplan bench service``: a trivial FastAPI app whose one route echoes a pydantic body.

The body has the shape of ``POST /v1/kinematics/endpoints``'s, so the difference between the
two is what the service adds (middleware, error handling, the kinematics, its response model).
"""

from fastapi import FastAPI
from pydantic import BaseModel

app = FastAPI()


class Body(BaseModel):
    tip: list[float]
    links: list[float]
    r1: float
    theta1: float
    theta2: float


@app.post("/echo")
async def echo(body: Body) -> Body:
    return body
