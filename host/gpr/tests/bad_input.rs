//! Truncated and corrupt files: an error naming the file and the byte offset, never a panic.

use groundenc_gpr::{read, ReadErrorKind};
use std::path::{Path, PathBuf};

fn shared(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/gpr-files")
        .join(name)
}

/// A scratch copy of shared files with `edit` applied to the main one.
fn scratch(test: &str, files: &[(&str, &str)], edit: impl FnOnce(&mut Vec<u8>)) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("groundenc-gpr-{test}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (from, to) in &files[1..] {
        std::fs::copy(shared(from), dir.join(to)).unwrap();
    }
    let (from, to) = files[0];
    let mut bytes = std::fs::read(shared(from)).unwrap();
    edit(&mut bytes);
    std::fs::write(dir.join(to), bytes).unwrap();
    dir.join(to)
}

#[test]
fn a_dzt_cut_inside_a_scan_names_the_offset_and_the_good_scans() {
    let path = scratch("cut-dzt", &[("GPRPy/GSSI/FILE____032.DZT", "a.DZT")], |b| {
        b.truncate(1024 + 10 * 1024 + 300)
    });
    let e = read(&path).unwrap_err();
    assert_eq!(
        e.kind,
        ReadErrorKind::Truncated {
            trace: 10,
            complete: 10
        }
    );
    assert_eq!(e.offset, 1024 + 10 * 1024);
    assert!(e.to_string().contains("a.DZT: at byte 11264"), "{e}");
}

#[test]
fn impossible_dzt_header_values_are_refused() {
    let path = scratch(
        "bits-dzt",
        &[("GPRPy/GSSI/FILE____032.DZT", "b.DZT")],
        |b| b[6] = 12,
    );
    assert!(matches!(
        read(&path).unwrap_err().kind,
        ReadErrorKind::BadField {
            field: "rh_bits",
            ..
        }
    ));
    let path = scratch(
        "range-dzt",
        &[("GPRPy/GSSI/FILE____032.DZT", "c.DZT")],
        |b| b[26..30].copy_from_slice(&f32::NAN.to_le_bytes()),
    );
    let e = read(&path).unwrap_err();
    assert_eq!(e.offset, 26);
    let path = scratch(
        "short-dzt",
        &[("GPRPy/GSSI/FILE____032.DZT", "d.DZT")],
        |b| b.truncate(500),
    );
    assert!(matches!(
        read(&path).unwrap_err().kind,
        ReadErrorKind::Truncated { trace: 0, .. }
    ));
}

#[test]
fn a_dt1_cut_short_or_without_its_hd_is_refused() {
    let files = [
        ("RGPR/cornino/cmp.DT1", "cmp.DT1"),
        ("RGPR/cornino/cmp.HD", "cmp.HD"),
    ];
    let trace = 128 + 2 * 500;
    let path = scratch("cut-dt1", &files, |b| b.truncate(5 * trace + 17));
    let e = read(&path).unwrap_err();
    assert_eq!(
        (e.offset, e.kind),
        (
            (5 * trace) as u64,
            ReadErrorKind::Truncated {
                trace: 5,
                complete: 5
            }
        )
    );
    let lonely = scratch("no-hd", &[("RGPR/cornino/cmp.DT1", "lonely.DT1")], |_| {});
    assert!(read(&lonely)
        .unwrap_err()
        .to_string()
        .contains("no .HD file"));
    let wrong_points = scratch("points-dt1", &files, |b| {
        b[8..12].copy_from_slice(&499f32.to_le_bytes())
    });
    let e = read(&wrong_points).unwrap_err();
    assert_eq!(e.offset, 8);
}

#[test]
fn a_corrupt_hd_is_named() {
    let dir = std::env::temp_dir().join(format!("groundenc-gpr-hd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(shared("RGPR/cornino/cmp.DT1"), dir.join("x.DT1")).unwrap();
    let hd = std::fs::read_to_string(shared("RGPR/cornino/cmp.HD")).unwrap();
    std::fs::write(
        dir.join("x.HD"),
        hd.replace("TOTAL TIME WINDOW  = 400.0000", "TOTAL TIME WINDOW  = nan"),
    )
    .unwrap();
    let e = read(&dir.join("x.DT1")).unwrap_err();
    assert!(
        matches!(
            e.kind,
            ReadErrorKind::BadField {
                field: "TOTAL TIME WINDOW",
                ..
            }
        ),
        "{e}"
    );
    assert!(e.path.ends_with("x.HD"));
    assert!(matches!(
        read(Path::new("line.sgy")).unwrap_err().kind,
        ReadErrorKind::UnknownFormat
    ));
}
