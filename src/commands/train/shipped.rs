//! Where the default preset finds the shipped pretrained backbone: a binary may run away from
//! the folder it was built in (`cargo install`, a copied `target/`), so the path is resolved
//! when a run starts, not only baked in at compile time.

use std::path::{Path, PathBuf};

/// The shipped backbone's place inside a checkout of the project.
pub const SHIPPED_BACKBONE_IN_CHECKOUT: &str = "weights/relmobnet_backbone.safetensors";

/// The shipped backbone of the checkout this binary was built from.
pub const SHIPPED_BACKBONE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/relmobnet_backbone.safetensors");

/// The shipped backbone as seen from `cwd`: the checkout's under `cwd` where there is one, else
/// the build folder's; `None` where neither file exists.
pub fn shipped_backbone_from(cwd: &Path) -> Option<PathBuf> {
    [cwd.join(SHIPPED_BACKBONE_IN_CHECKOUT), PathBuf::from(SHIPPED_BACKBONE)].into_iter().find(|p| p.is_file())
}

/// The error where neither place holds the shipped backbone.
pub fn missing_shipped_backbone(cwd: &Path) -> String {
    format!(
        "the default preset fine-tunes the shipped backbone, found neither at {} nor at {} (the folder this \
         binary was built in): run from a checkout of the project, or pass --weights FILE (or --weights none \
         to start from a random initialisation)",
        cwd.join(SHIPPED_BACKBONE_IN_CHECKOUT).display(),
        SHIPPED_BACKBONE
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkout under the working directory wins over the build folder's file; with neither
    /// the build folder's, which exists in the tree these tests run in.
    #[test]
    fn the_checkout_under_the_working_directory_comes_first() {
        let dir = std::env::temp_dir().join(format!("relmobnet-shipped-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("weights")).unwrap();
        assert_eq!(shipped_backbone_from(&dir), Some(PathBuf::from(SHIPPED_BACKBONE)));
        std::fs::write(dir.join(SHIPPED_BACKBONE_IN_CHECKOUT), b"x").unwrap();
        assert_eq!(shipped_backbone_from(&dir), Some(dir.join(SHIPPED_BACKBONE_IN_CHECKOUT)));
        std::fs::remove_dir_all(&dir).unwrap();
        let message = missing_shipped_backbone(&dir);
        assert!(message.contains(SHIPPED_BACKBONE) && message.contains("--weights"), "{message}");
    }
}
