//! Rendering of the arena to RGB frames, PNG and GIF.
