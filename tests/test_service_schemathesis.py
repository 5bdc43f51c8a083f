"""Property-based API tests from the app's own OpenAPI document (schemathesis).

Positive and negative cases, a bounded number of examples a route: the service never
answers 5xx, and every response matches the documented status codes and schemas.
"""

import atexit
import shutil
import tempfile
from pathlib import Path

import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis import GenerationMode
from schemathesis.specs.openapi.checks import positive_data_acceptance
from trunkplan.service.app import create_app
from trunkplan.service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
_tmp = Path(tempfile.mkdtemp(prefix="trunkplan-st-"))
shutil.copytree(ROOT / "scenes", _tmp / "scenes")
TOKEN = "schemathesis-token"
# schemathesis sends token-less requests on purpose: no back-off or rate limit in its way
app = create_app(Settings(scenes_dir=_tmp / "scenes", pool_size=1, max_time_limit=2.0, api_token=TOKEN,
                          auth_failures=10**6, plan_burst=10**6))
_client = TestClient(app)
_client.__enter__()  # run the lifespan (pool, controller) for the whole module


@atexit.register
def _cleanup() -> None:
    _client.__exit__(None, None, None)
    shutil.rmtree(_tmp, ignore_errors=True)


schema = schemathesis.openapi.from_asgi("/openapi.json", app)
schema.config.generation.update(modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE], max_examples=20)


@schema.parametrize()
@settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck))
def test_api_conforms(case):
    # Schema-valid bodies may still be rejected for domain reasons (an unreachable tip, lengths
    # that disagree): those are documented 4xx problems, so positive-data acceptance is not asserted.
    case.call_and_validate(excluded_checks=[positive_data_acceptance])


@schema.auth()
class BearerToken:
    """Positive cases carry the service's token; schemathesis also sends requests without it."""

    def get(self, case, context):
        return TOKEN

    def set(self, case, data, context):
        case.headers = {**(case.headers or {}), "Authorization": f"Bearer {data}"}
