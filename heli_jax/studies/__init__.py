"""Studies at scale: Monte Carlo robustness runs, chunked, checkpointed and spread over devices."""
