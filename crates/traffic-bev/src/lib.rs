//! Bird's-eye view analytics: metric positions, speed, heading, road region, 3D boxes and traffic states.
