"""The plant's command line is ``abs-plant`` (``python -m abs_bench.plant``): it reads
scenario files, which are the bench's. The plant package itself imports nothing of the bench."""

import sys

print("python -m plant_emulator: the plant's command line is abs-plant (python -m abs_bench.plant)",
      file=sys.stderr)
sys.exit(2)
