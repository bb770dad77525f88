//! dpdata train: the compact Diffusion Policy trainer on candle. Not built yet; the crate exists so the
//! workspace keeps its layout and dependency direction.
