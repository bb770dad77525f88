//! dpdata viz: Rerun recordings of demonstrations, coverage and generated modes. Not built yet; the
//! crate exists so the workspace keeps its layout and dependency direction.
