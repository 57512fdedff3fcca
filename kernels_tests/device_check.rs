//! `scripts/device_check.sh`, the ready check for real GPUs: on a machine whose adapters are
//! all software it must stop with exit code 2 and say so (not hang, not report lavapipe as a
//! GPU); where a GPU adapter exists it must pick that one.

use std::path::Path;
use std::process::Command;

/// A copy of the script beside a bundle holding only the CLI, as `prepare` would leave it.
fn checkout_with_bundle(dir: &Path) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::create_dir_all(dir.join("scripts")).unwrap();
    std::fs::create_dir_all(dir.join("dist/device")).unwrap();
    std::fs::copy(root.join("scripts/device_check.sh"), dir.join("scripts/device_check.sh")).unwrap();
    std::fs::copy(env!("CARGO_BIN_EXE_relmobnet"), dir.join("dist/device/relmobnet")).unwrap();
    std::fs::write(dir.join("dist/device/tests.txt"), "").unwrap();
    std::fs::write(dir.join("dist/device/built_in.txt"), format!("{}\n", dir.display())).unwrap();
    std::fs::write(dir.join("dist/device/commit.txt"), "test\n").unwrap();
}

#[test]
fn device_check_refuses_software_adapters_and_picks_a_gpu_when_there_is_one() {
    let dir = std::env::temp_dir().join(format!("relmobnet-device-check-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    checkout_with_bundle(&dir);
    let gpu = relmobnet::gpu::list_adapters().into_iter().find(|a| !a.software);
    let out = Command::new("bash")
        .arg(dir.join("scripts/device_check.sh"))
        .args(["--no-tests", "--batches", "", "--out"])
        .arg(dir.join("check.json"))
        .env_remove("RELMOBNET_ADAPTER")
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    match gpu {
        None => {
            assert_eq!(out.status.code(), Some(2), "stdout: {stdout}\nstderr: {stderr}");
            assert!(stderr.contains("no GPU adapter") && stderr.contains("--accept-software"), "{stderr}");
            assert!(!dir.join("check.json").exists(), "no report may be written without a GPU");
        }
        Some(a) => {
            assert!(out.status.success(), "stdout: {stdout}\nstderr: {stderr}");
            assert!(stdout.contains(&format!("using adapter: {}", a.name)), "{stdout}");
        }
    }
    // A missing bundle is its own clear error.
    std::fs::remove_file(dir.join("dist/device/relmobnet")).unwrap();
    let out = Command::new("bash").arg(dir.join("scripts/device_check.sh")).output().unwrap();
    assert_eq!(out.status.code(), Some(64));
    assert!(String::from_utf8_lossy(&out.stderr).contains("device_check.sh prepare"));
    let _ = std::fs::remove_dir_all(&dir);
}
