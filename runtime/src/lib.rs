//! Station runtime: real-time loop, lock-free hand-over buffers, recorder, teleoperation state machine.
