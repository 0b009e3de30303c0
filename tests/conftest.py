"""The fast tier for work on one file: `make test-fast` (pytest --fast) runs every test that checks behaviour inside
the test process (buffers, windows, gradients, networks, checkpoints, the reports' numbers, the sibling code) and skips
each test that starts a subprocess: the agents' end-to-end runs, the sweeps, SLURM, the benchmarks. `make test` and CI
run everything."""

import subprocess

import pytest


def pytest_addoption(parser):
    parser.addoption(
        "--fast", action="store_true", help="skip every test that starts a subprocess (the end-to-end runs): `make test-fast`"
    )


@pytest.fixture(scope="session", autouse=True)
def fast_tier(request):
    """Under --fast, starting a subprocess skips the test (or the fixture) that starts it."""
    if not request.config.getoption("--fast"):
        yield
        return

    def skip(*args, **kwargs):
        pytest.skip("starts a subprocess (an end-to-end run): `make test` runs it")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(subprocess, "Popen", skip)  # subprocess.run, check_output and call all start one through Popen
        yield
