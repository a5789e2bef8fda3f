"""vatutor: a course on virtual humans with neural implicit functions and point-based models."""
import os

# The same numbers on every x86-64 CPU with AVX2 or newer: MKL's conditional numerical
# reproducibility and ATen's kernels pinned to AVX2. An AVX-512 machine otherwise sums in another
# order, and a lecture that trains prints other digits than its text. Both are read at torch's
# first kernel call, so importing vatutor right after torch is early enough.
os.environ.setdefault("MKL_CBWR", "AVX2")
os.environ.setdefault("ATEN_CPU_CAPABILITY", "avx2")

__version__ = "0.1.0"
