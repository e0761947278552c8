//! Monodepth2's KITTI split lists, built into the library (as Monodepth2 and GroCo ship them in
//! their repositories) so that `--split eigen` works wherever groco runs. The files themselves,
//! with their provenance and licence, are in the repository's `data/splits/`.

use std::path::Path;

use super::split::{parse_split, KittiError, SplitLine};

/// `(name, file, text)` of every built-in list.
const LISTS: [(&str, &str, &str); 4] = [
    ("eigen", "test_files.txt", include_str!("../../../../data/splits/eigen/test_files.txt")),
    ("eigen_benchmark", "test_files.txt", include_str!("../../../../data/splits/eigen_benchmark/test_files.txt")),
    ("eigen_zhou", "train_files.txt", include_str!("../../../../data/splits/eigen_zhou/train_files.txt")),
    ("eigen_zhou", "val_files.txt", include_str!("../../../../data/splits/eigen_zhou/val_files.txt")),
];

/// The names of the built-in splits, for messages.
pub const SPLIT_NAMES: [&str; 3] = ["eigen", "eigen_benchmark", "eigen_zhou"];

/// The built-in list `file` (`test_files.txt`, `train_files.txt`, `val_files.txt`) of split
/// `name`, parsed; `None` when groco has no such list.
pub fn named_split(name: &str, file: &str) -> Option<Result<Vec<SplitLine>, KittiError>> {
    LISTS
        .iter()
        .find(|(n, f, _)| *n == name && *f == file)
        .map(|(n, f, text)| parse_split(text, &Path::new("splits").join(n).join(f)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_lists_have_monodepth2s_line_counts() {
        let count = |n, f| named_split(n, f).unwrap().unwrap().len();
        assert_eq!(count("eigen", "test_files.txt"), 697);
        assert_eq!(count("eigen_benchmark", "test_files.txt"), 652);
        assert_eq!(count("eigen_zhou", "train_files.txt"), 39810);
        assert_eq!(count("eigen_zhou", "val_files.txt"), 4424);
        let first = &named_split("eigen", "test_files.txt").unwrap().unwrap()[0];
        assert_eq!((first.drive.as_str(), first.frame), ("2011_09_26/2011_09_26_drive_0002_sync", 69));
        assert!(named_split("eigen", "train_files.txt").is_none() && named_split("kitti", "test_files.txt").is_none());
    }
}
