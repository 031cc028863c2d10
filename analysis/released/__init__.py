"""The authors' released agent in the study (profile `released`, study/released.py): its table
beside the paper's and the study's nominal agents (agent), the calibration of their recipe against
its fingerprints (calibration), the robust arms against their controls (arms), what selecting a
snapshot does (selection), and the page that puts them together (page).

`load` does the IO (receipts -> runs -> episodes and metrics); every other function is a pure
table over its frames. Rewards are return / 100.
"""

from analysis.released.runs import SNAPSHOT_FILES, load
from analysis.released.page import outputs

__all__ = ["SNAPSHOT_FILES", "load", "outputs"]
