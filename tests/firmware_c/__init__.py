"""Tests of firmware_c/: the C firmware bit-exact with the model, its build, the emulated MCU."""
