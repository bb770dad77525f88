//! dpdata augment: geometric mirroring, random erasing and synthetic demos for under-covered modes.
//! Not built yet; the crate exists so the workspace keeps its layout and dependency direction.
