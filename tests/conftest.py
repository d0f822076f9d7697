import sys
from pathlib import Path

# tests/naive.py holds the NumPy twins of the Numba kernels.
sys.path.insert(0, str(Path(__file__).parent))
