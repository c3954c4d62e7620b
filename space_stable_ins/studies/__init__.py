"""Studies built on the core: requirements, physics, Monte Carlo, covariance, attribution, bandwidth."""
