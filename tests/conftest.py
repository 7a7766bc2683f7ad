"""Shared test setup: the OpenMP policy must be set before anything imports torch."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import tempfile

# The verdict cache's machine key (safenet_core.annotation.verdicts) lives outside the session
# folders; the tests keep theirs in a folder of their own rather than the user's ~/.cache.
os.environ.setdefault("SAFENET_CACHE_DIR", tempfile.mkdtemp(prefix="safenet-test-cache-"))
