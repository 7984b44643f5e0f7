"""Schemathesis against /openapi.json of the real server: no 500s, and every response matches its schema.

At 200 examples per operation (the hardening issue's bar) the run takes minutes, so it is marked ``slow``; CI
runs it all the same (``.ci/run`` runs the whole suite).

The operations are listed here (and checked against the document) rather than collected by
``schemathesis.pytest``, whose lazy loader does not run under this pytest version.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

OPERATIONS = [
    ("GET", "/healthz"), ("GET", "/readyz"), ("GET", "/v1/models"), ("GET", "/metrics"),
    ("POST", "/v1/registration/correspondences"), ("POST", "/v1/registration/correspondences/batch"),
    ("POST", "/v1/registration/pointclouds"), ("POST", "/v1/essential/correspondences"),
    ("POST", "/v1/essential/correspondences/batch"), ("POST", "/v1/essential/images"),
    ("POST", "/v1/subspace/detect"),
]
MAX_EXAMPLES = 200  # per operation


@pytest.fixture(scope="session")
def api_schema(server):
    return schemathesis.openapi.from_url(f"{server.base_url}/openapi.json")


def test_the_list_covers_every_documented_operation(api_schema):
    documented = {(operation.method.upper(), operation.path)
                  for operation in (result.ok() for result in api_schema.get_all_operations())}
    assert documented == set(OPERATIONS)


@pytest.mark.slow
@pytest.mark.parametrize("method, path", OPERATIONS, ids=[f"{m} {p}" for m, p in OPERATIONS])
def test_no_server_errors_and_responses_match_the_schema(api_schema, method, path):
    operation = api_schema[path][method]

    @given(case=operation.as_strategy())
    @settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    def check(case):
        # Schema-valid bodies may still be unusable by contract (too few rows, singular K, an unserved
        # dimension): a documented 400, so "positive data is accepted" does not hold; every other check does.
        case.call_and_validate(excluded_checks=[positive_data_acceptance], timeout=60)

    check()
