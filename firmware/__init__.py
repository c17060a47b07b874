"""The drive's firmware: ISRs, controllers, fixed-point math and the board's register view.

This package is what would run on the drive's processor. It imports numpy and numba only,
never `plant` or `hil`: the firmware sees ADC codes, encoder counts and CAN frames, nothing
of the plant's true state (see docs/architecture.md).
"""
