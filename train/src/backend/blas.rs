//! OpenBLAS's `cblas_sgemm`, loaded at run time when the machine has it (Debian's
//! `libopenblas0`): faster than gemm's kernels for the U-Net's products (measured in
//! `train/NOTES.md`). Without it, [`super::matmul::matmul`] uses gemm.
//!
//! OpenBLAS picks its kernels from the CPU model when it loads; a model newer than the library
//! (Debian 12 ships 0.3.21) falls back to generic kernels, several times slower. So unless `OPENBLAS_CORETYPE` is
//! set, it is set from the CPU's features before the library is opened. OpenBLAS runs
//! single-threaded: [`super::matmul::matmul`] shares a product's parts between rayon's threads, so
//! the program has one thread pool, not two competing for the cores. `DPDATA_BLAS=gemm` turns
//! OpenBLAS off.

use std::sync::OnceLock;

/// `cblas_sgemm(layout, trans_a, trans_b, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc)`.
type Sgemm = unsafe extern "C" fn(
    i32,
    i32,
    i32,
    i32,
    i32,
    i32,
    f32,
    *const f32,
    i32,
    *const f32,
    i32,
    f32,
    *mut f32,
    i32,
);
type SetThreads = unsafe extern "C" fn(i32);

const ROW_MAJOR: i32 = 101;
const NO_TRANS: i32 = 111;
const TRANS: i32 = 112;

/// Sets OpenBLAS's environment before it loads, unless the user set it: one thread
/// (`OPENBLAS_NUM_THREADS=1`: every call runs on its caller and rayon's threads share a product's
/// parts; otherwise OpenBLAS starts a pool of its own when it loads) and the core type from the CPU's
/// features. It changes the process environment, so it runs only from [`crate::prepare_process`]
/// before any thread starts; without it (a library user, an in-process test) OpenBLAS still runs
/// correctly, with the kernels its own CPU detection picks and one thread set after it loads.
pub(crate) fn set_environment() {
    if std::env::var_os("OPENBLAS_NUM_THREADS").is_none() {
        std::env::set_var("OPENBLAS_NUM_THREADS", "1");
    }
    if std::env::var_os("OPENBLAS_CORETYPE").is_none() {
        if let Some(core) = core_type() {
            std::env::set_var("OPENBLAS_CORETYPE", core);
        }
    }
}

/// The loaded library and its product.
pub(crate) struct Blas {
    sgemm: Sgemm,
    /// Keeps the functions' code mapped.
    _library: libloading::Library,
}

/// One operand: row-major (`trans` false) or the transpose of a row-major matrix, with its
/// leading dimension.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Operand {
    pub(crate) data: *const f32,
    pub(crate) trans: bool,
    pub(crate) ld: usize,
}

impl Blas {
    /// The library, opened on first use (None if absent or turned off).
    pub(crate) fn get() -> Option<&'static Blas> {
        static BLAS: OnceLock<Option<Blas>> = OnceLock::new();
        BLAS.get_or_init(Blas::open).as_ref()
    }

    #[allow(unsafe_code)]
    fn open() -> Option<Blas> {
        if std::env::var("DPDATA_BLAS").is_ok_and(|v| v == "gemm") {
            return None;
        }
        // SAFETY: loading OpenBLAS runs its initialisers, which only detect the CPU and set up its
        // buffers; the two symbols have the C signatures declared above (cblas.h), and with one
        // thread each call runs on its caller, so parts of a product may run concurrently.
        unsafe {
            let library = ["libopenblas.so.0", "libopenblas.so"]
                .into_iter()
                .find_map(|name| libloading::Library::new(name).ok())?;
            let sgemm = *library.get::<Sgemm>(b"cblas_sgemm\0").ok()?;
            let set_threads = *library
                .get::<SetThreads>(b"openblas_set_num_threads\0")
                .ok()?;
            set_threads(1);
            Some(Blas {
                sgemm,
                _library: library,
            })
        }
    }

    /// `c = a b + beta c` for `a` `m x k`, `b` `k x n`, `c` row-major `m x n` with leading
    /// dimension `ldc`, on the calling thread.
    ///
    /// # Safety
    /// `a` and `b` must point to matrices of the given sizes and leading dimensions, `c` to `m * n`
    /// writable values that alias neither.
    #[allow(unsafe_code, clippy::too_many_arguments)]
    pub(crate) unsafe fn sgemm(
        &self,
        (m, k, n): (usize, usize, usize),
        a: Operand,
        b: Operand,
        beta: f32,
        c: *mut f32,
        ldc: usize,
    ) {
        let flag = |t: bool| if t { TRANS } else { NO_TRANS };
        (self.sgemm)(
            ROW_MAJOR,
            flag(a.trans),
            flag(b.trans),
            m as i32,
            n as i32,
            k as i32,
            1.0,
            a.data,
            a.ld as i32,
            b.data,
            b.ld as i32,
            beta,
            c,
            ldc as i32,
        );
    }
}

/// The OpenBLAS kernel family this CPU runs, from its features (None: let OpenBLAS decide).
fn core_type() -> Option<&'static str> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512vl")
        {
            return Some("SkylakeX");
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Some("Haswell");
        }
    }
    None
}
