//! cemd learner.
