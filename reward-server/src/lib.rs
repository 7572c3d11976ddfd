//! cemd reward server: the EMD math.
