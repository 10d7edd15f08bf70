from click.testing import CliRunner

from tracker_lite import __version__
from tracker_lite.cli import main


def test_version():
    res = CliRunner().invoke(main, ["--version"])
    assert res.exit_code == 0
    assert __version__ in res.output
