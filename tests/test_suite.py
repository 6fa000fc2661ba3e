"""make test's phases collect only their files (tests/helpers/suite.py): the static scan must see every mark."""
import glob
import os
import re

import pytest

from tests.helpers.suite import TESTS, phase_files

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time


def test_every_test_file_is_collected_by_some_phase():
    files = phase_files()
    every = sorted(glob.glob(os.path.join(TESTS, "test_*.py")))
    assert sorted({p for paths in files.values() for p in paths}) == every
    assert os.path.join(TESTS, "test_suite.py") in files["pure"]
    assert os.path.join(TESTS, "test_suite.py") not in files["rest"]  # the whole module is pure


def test_the_phase_marks_are_written_in_the_test_files_only():
    # A mark added elsewhere (a conftest hook, a helper) would escape the scan, and its tests the phase.
    for path in [os.path.join(TESTS, "conftest.py"), *glob.glob(os.path.join(TESTS, "helpers", "*.py"))]:
        if os.path.basename(path) == "suite.py":
            continue
        with open(path) as f:
            text = f.read()
        assert not re.search(r"""mark\.(wall|pure)\b|add_marker\(\s*["'](wall|pure)""", text), path
