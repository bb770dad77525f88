//! Links libjpeg-turbo's TurboJPEG library (2.0 or later) statically, from the folder pkg-config
//! names for `libturbojpeg` (Debian: `apt-get install libturbojpeg0-dev`; `make` installs it).

fn main() {
    println!("cargo:rerun-if-env-changed=PKG_CONFIG_PATH");
    let library = pkg_config::Config::new()
        .atleast_version("2.0")
        .cargo_metadata(false)
        .probe("libturbojpeg")
        .unwrap_or_else(|e| missing(&e.to_string()));
    let libdir = pkg_config::get_variable("libturbojpeg", "libdir").unwrap_or_default();
    let folders = library
        .link_paths
        .into_iter()
        .chain((!libdir.is_empty()).then(|| libdir.into()));
    let folder = folders
        .into_iter()
        .find(|folder| folder.join("libturbojpeg.a").is_file())
        .unwrap_or_else(|| {
            missing("pkg-config found libturbojpeg, but no libturbojpeg.a beside it")
        });
    println!("cargo:rustc-link-search=native={}", folder.display());
    println!("cargo:rustc-link-lib=static=turbojpeg");
}

fn missing(why: &str) -> ! {
    panic!(
        "dpdata-media encodes JPEG frames with libjpeg-turbo's static TurboJPEG library: {why}. \
         Install it (Debian/Ubuntu: apt-get install libturbojpeg0-dev) or point PKG_CONFIG_PATH at \
         a libjpeg-turbo 2.x/3.x install"
    )
}
