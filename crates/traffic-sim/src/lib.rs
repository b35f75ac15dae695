//! Synthetic traffic scenes with exact ground truth: camera, satellite texture and moving road users.
