"""The simulation loop: the rollout in one ``lax.scan``, integrators, sensors, disturbances, references."""
