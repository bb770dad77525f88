//! Layer 2 of dpdata: behaviour modes, over `dpdata-core` and the dataset format.
//! Holds k-means with the silhouette's choice of k and path resampling (`kmeans`), and a dataset's
//! episode modes by a frozen model (`episodes`: `dpdata/modes.parquet` and `modes.json`).

pub mod episodes;
pub mod kmeans;
