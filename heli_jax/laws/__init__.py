"""Control laws and observers: the TSC (eqs. 5-13, 32), the NSO (eq. 25), the baselines, the lab's LQR+I and the rotor-lag compensation."""
