"""Requests generated from the API's own OpenAPI document (schemathesis), sent to the real
uvicorn server on loopback with a store holding estimates, alarms and events: no request may
give a server error, every response must match its documented schema, and refused changes
must stay refused."""

import time

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import negative_data_rejection, not_a_server_error, response_schema_conformance
from test_api import Server, estimate

from services.api import ApiSettings


@pytest.fixture(scope="module")
def api_schema(tmp_path_factory):
    db = tmp_path_factory.mktemp("schema") / "a.sqlite"
    with Server(ApiSettings(db=str(db), flush_period=0.02, token="t0ken")) as s:
        hub = s.app.state.hub
        for k in range(300):
            hub.ingest("estimate", estimate(k * 0.01, axle="axle1"))
        hub.ingest("alarm", {"v": 1, "kind": "alarm", "vehicle": "t1", "axle": "axle1", "seq": 0, "t": 0.5,
                             "event": "onset", "condition": "low"})  # fmt: skip
        time.sleep(0.2)
        schema = schemathesis.openapi.from_url(f"http://127.0.0.1:{s.port}/openapi.json")
        # the streams never end by themselves; they have their own tests
        yield schema.exclude(path="/stream")


def operations(schema):
    return [r.ok() for r in schema.get_all_operations()]


# schemathesis's own pytest plug-in (from_fixture) fails on pytest 9, so the cases are drawn here
def test_no_server_error_and_documented_responses(api_schema):
    ops = operations(api_schema)
    paths = {op.path for op in ops}
    assert {"/axles/{axle}/history", "/alarms/{alarm_id}/acknowledge", "/health"} <= paths
    tried = {}
    for op in ops:
        name = f"{op.method.upper()} {op.path}"
        tried[name] = 0

        @given(case=op.as_strategy())
        @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def check(case):
            response = case.call(timeout=10)
            case.validate_response(
                response, checks=[not_a_server_error, response_schema_conformance, negative_data_rejection]
            )
            if case.method == "POST":
                # generated requests carry no token: a change is never made
                assert response.status_code in (401, 422), response.text
            tried[case.operation.method.upper() + " " + case.operation.path] += 1

        check()
    assert all(n >= 1 for n in tried.values()), tried
    print("requests per operation:", tried)


def test_every_number_of_an_estimate_has_a_description_with_its_unit():
    """The OpenAPI document of the real app: each numeric field of the estimate (Friction, the
    live one; EstimateRow, the stored one) is described, its unit in brackets ([-] where it has
    none), so /docs shows what each number is and in what."""
    import re

    from services.api import ApiSettings, create_app

    schemas = create_app(ApiSettings()).openapi()["components"]["schemas"]
    unitless = []
    for name in ("Friction", "EstimateRow"):
        for field, prop in schemas[name]["properties"].items():
            types = {prop.get("type")} | {a.get("type") for a in prop.get("anyOf", [])}
            if types & {"number", "integer"} and not re.search(r"\[[^\]]+\]", prop.get("description", "")):
                unitless.append(f"{name}.{field}")
    assert unitless == []
    assert len(schemas["Friction"]["properties"]) > 20
