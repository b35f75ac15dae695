//! MOMCT multi-class multi-object tracking, MOTChallenge I/O and MOT metrics.
