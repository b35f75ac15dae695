//! Traffic-Net: video from a fixed traffic camera in, metric traffic information out (facade and CLI).
