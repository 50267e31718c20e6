"""The physical model: the plant of eq. (1) and its parameters (Table 1), gains, rigs, and the math they share."""
