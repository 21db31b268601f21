"""The installed versions recorded beside results and benchmark figures."""

from __future__ import annotations

import numpy as np

from glk_env.versions import TRACKED_PACKAGES, installed_versions, machine


def test_versions_are_the_installed_ones():
    versions = installed_versions()
    assert set(versions) == set(TRACKED_PACKAGES)
    assert versions["numpy"] == np.__version__


def test_a_package_that_is_not_installed_is_none():
    assert installed_versions(("no-such-distribution-glk",)) == {"no-such-distribution-glk": None}


def test_results_json_records_machine_and_versions():
    from glk_env.bench.protocol import BenchResult
    from glk_env.bench.report import results_json

    result = BenchResult(record={"recording": "r", "models": {}}, agent=np.zeros(0, np.int64),
                         t0=np.zeros(0))
    doc = results_json([result])
    assert doc["machine"]["versions"]["numpy"] == np.__version__
    assert doc["machine"]["cpus"] == machine()["cpus"]
