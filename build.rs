//! With the `classical` feature: compiles src/classical/opencv_shim.cpp (the baseline's OpenCV
//! calls behind a C interface) against the system's OpenCV 4, found by pkg-config, and links
//! the four OpenCV modules it uses. Without the feature this does nothing.

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    // Cargo builds this script with the package's features as cfg, as it does the crate.
    #[cfg(feature = "classical")]
    build_opencv_shim();
}

#[cfg(feature = "classical")]
fn build_opencv_shim() {
    const SHIM: &str = "src/classical/opencv_shim.cpp";
    /// What the shim calls: SIFT and the matcher (features2d, flann), the essential matrix and
    /// recoverPose (calib3d), and their common ground (core, imgproc).
    const MODULES: [&str; 5] = ["opencv_calib3d", "opencv_features2d", "opencv_flann", "opencv_imgproc", "opencv_core"];
    println!("cargo:rerun-if-changed={SHIM}");
    println!("cargo:rerun-if-env-changed=PKG_CONFIG_PATH");
    let pkg_config = |args: &[&str]| -> String {
        let out = std::process::Command::new("pkg-config").args(args).arg("opencv4").output().unwrap_or_else(|e| {
            panic!("the `classical` feature needs pkg-config and OpenCV 4 (bash scripts/install_opencv.sh): {e}")
        });
        if !out.status.success() {
            panic!(
                "the `classical` feature needs OpenCV 4's development files, which pkg-config does not find \
                 (bash scripts/install_opencv.sh installs libopencv-dev): {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        String::from_utf8(out.stdout).expect("pkg-config prints UTF-8")
    };
    let mut build = cc::Build::new();
    build.cpp(true).std("c++17").file(SHIM).warnings(true);
    for dir in pkg_config(&["--cflags-only-I"]).split_whitespace().filter_map(|f| f.strip_prefix("-I")) {
        build.include(dir);
    }
    build.compile("relmobnet_opencv_shim");
    for dir in pkg_config(&["--libs-only-L"]).split_whitespace().filter_map(|f| f.strip_prefix("-L")) {
        println!("cargo:rustc-link-search=native={dir}");
    }
    let libdir = pkg_config(&["--variable=libdir"]);
    println!("cargo:rustc-link-search=native={}", libdir.trim());
    for module in MODULES {
        println!("cargo:rustc-link-lib=dylib={module}");
    }
}
