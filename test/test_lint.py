"""The ament linters as tests, as ROS 2 packages run them (flake8 at 99 columns, pep257)."""

from pathlib import Path

from ament_flake8.main import main_with_errors as flake8_main
from ament_pep257.main import main as pep257_main
import pytest

ROOT = Path(__file__).resolve().parent.parent
LINTED = ('cd_core', 'cd_plant_sim', 'cd_design', 'cd_identify', 'cd_control', 'test', 'bench',
          'setup.py')
SOURCES = [str(ROOT / p) for p in LINTED if (ROOT / p).exists()]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = flake8_main(argv=['--linelength', '99', *SOURCES])
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = pep257_main(argv=[*SOURCES])
    assert rc == 0, 'Found code style errors / warnings'
