//! Accuracy metrics.
