"""Real-time machinery shared by the master and slave programs: the absolute-deadline
rate loop, the runner that owns the 1 kHz loop, the receive path and shutdown, and the
``teleop up`` launcher."""

#: How long [us] the master, slave and relay loops busy-wait before each deadline, after
#: a timed sleep with a 1 ns timer slack (``--spin-us``; docs/arm-performance.md, *The
#: spin*). The sleep's own overshoot under SCHED_FIFO is about 14 us at p50 and 26-40 us
#: at p99 (measured at load 16), so a longer spin only burns CPU: each 10 us of spin costs
#: each program about 10 ms of CPU per second.
DEFAULT_SPIN_US = 50.0
