"""Where the tests look for hBayesDM's example choice data (GPL-3, not shipped with zltorch).

``bandit2arm_exampleData.txt`` comes with the hBayesDM package (its ``extdata`` folder; README,
"Fitting choice data"). The tests read it from the folder named by the environment variable
``ZLTORCH_HBAYESDM_DIR``, else from ``../shared/data/hbayesdm`` beside the checkout; a test that
needs it skips, saying where it looked, when the file is absent.
"""

import os
from pathlib import Path

import pytest

HBAYESDM_DIR = Path(os.environ.get("ZLTORCH_HBAYESDM_DIR")
                    or Path(__file__).resolve().parents[2] / "shared" / "data" / "hbayesdm")
BANDIT = HBAYESDM_DIR / "bandit2arm_exampleData.txt"
needs_bandit = pytest.mark.skipif(
    not BANDIT.exists(),
    reason=f"hBayesDM example data not found at {BANDIT} (set ZLTORCH_HBAYESDM_DIR to the folder "
           f"holding bandit2arm_exampleData.txt)")

#: HDDM's example of the probabilistic selection task with response times (``rlddm_data.csv``
#: from ``hddm/examples`` of the HDDM repository, BSD): from ``ZLTORCH_HDDM_DIR``, else from
#: ``../shared/data/hddm`` beside the checkout.
HDDM_DIR = Path(os.environ.get("ZLTORCH_HDDM_DIR")
                or Path(__file__).resolve().parents[2] / "shared" / "data" / "hddm")
RLDDM = HDDM_DIR / "rlddm_data.csv"
needs_rlddm = pytest.mark.skipif(
    not RLDDM.exists(),
    reason=f"HDDM's rlddm_data.csv not found at {RLDDM} (set ZLTORCH_HDDM_DIR to its folder)")

#: hBayesDM's go/no-go example (gng_exampleData.txt, in the hbayesdm 1.1.1 source distribution:
#: `pip download --no-deps hbayesdm==1.1.1`, then hbayesdm/common/extdata/), looked for in the same
#: folder.
GNG = HBAYESDM_DIR / "gng_exampleData.txt"
needs_gng = pytest.mark.skipif(
    not GNG.exists(),
    reason=f"hBayesDM's go/no-go example not found at {GNG} (set ZLTORCH_HBAYESDM_DIR to the "
           f"folder holding gng_exampleData.txt)")
