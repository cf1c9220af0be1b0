"""asv (airspeed velocity) benchmarks of feedbackopt's core step: a history over commits."""
