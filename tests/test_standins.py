"""trunkplan.standins: stand-ins for modules a library imports but a command never uses."""

import subprocess
import sys

CODE = r"""
import sys
from trunkplan.standins import Deferred, DeferredNames, stand_ins

assert "fractions" not in sys.modules and "statistics" not in sys.modules
with stand_ins({"fractions": DeferredNames("fractions"), "statistics": Deferred("statistics")}):
    from fractions import Fraction  # what a library binds at its import
    import statistics
    assert type(sys.modules["fractions"]) is DeferredNames
assert "fractions" not in sys.modules and "statistics" not in sys.modules  # taken out again
assert not hasattr(statistics, "__path__")  # probes do not import it
assert Fraction(1, 3) + Fraction(1, 6) == Fraction(1, 2)  # the real class, imported on the call
assert type(sys.modules["fractions"]).__name__ == "module"
assert Fraction.from_float(0.5) == Fraction(1, 2)  # attributes of the real class
assert statistics.median([3, 1, 2]) == 2 and type(sys.modules["statistics"]).__name__ == "module"

# used while the stand-in is still in place: the real module takes its place for good
assert "colorsys" not in sys.modules
with stand_ins({"colorsys": DeferredNames("colorsys")}):
    from colorsys import rgb_to_hsv
    assert rgb_to_hsv(1.0, 0.0, 0.0) == (0.0, 1.0, 1.0)
    assert type(sys.modules["colorsys"]).__name__ == "module"
assert type(sys.modules["colorsys"]).__name__ == "module"

# an imported module is never replaced
import json
with stand_ins({"json": Deferred("json")}):
    assert sys.modules["json"] is json
print("ok")
"""


def test_stand_ins_defer_the_import_and_give_the_real_module_on_use():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
