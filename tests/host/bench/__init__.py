"""Tests of host/bench/: the lock-step loop, the kernel, the process runner, --measure."""
