"""Side-by-side timings of wfrecon against numpy/scipy; the same as `wfrecon bench`.

OPENBLAS_NUM_THREADS=1 python benches/compare.py [--quick] [--only lsq,fourier]
"""

import os
import sys

os.environ["OPENBLAS_NUM_THREADS"] = "1"

from wfrecon.tools.bench import main  # noqa: E402

if __name__ == "__main__":
    main(sys.argv[1:])
