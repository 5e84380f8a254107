//! The calibration file: the shipped example loads; malformed files are refused with an error
//! naming the field.

use calibration::{CalibError, CalibrationFile};

const EXAMPLE: &str = include_str!("../config/calibration.example.toml");

fn refused(text: &str) -> String {
    match CalibrationFile::from_toml_str(text) {
        Ok(_) => panic!("accepted a malformed file"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn example_file_is_the_default_simulated_cell() {
    let file = CalibrationFile::from_toml_str(EXAMPLE).unwrap();
    assert_eq!(file, sim_hw::camera::default_calibration(1280, 720));
    let again = CalibrationFile::from_toml_str(&file.to_toml_string().unwrap()).unwrap();
    assert_eq!(again, file);
}

#[test]
fn nan_and_infinity_are_refused_by_name() {
    let e = refused(&EXAMPLE.replace(
        "translation = [0.55, 0.0, 1.2]",
        "translation = [0.55, nan, 1.2]",
    ));
    assert!(
        e.contains("bin_camera.camera_to_base.translation[1]"),
        "{e}"
    );
    let e = refused(&EXAMPLE.replace("grid_unit_m = 0.05", "grid_unit_m = inf"));
    assert!(e.contains("grid_unit_m") && e.contains("finite"), "{e}");
    let e = refused(&EXAMPLE.replace("ppy = 359.5", "ppy = -inf"));
    assert!(e.contains("bin_camera.intrinsics.ppy"), "{e}");
}

#[test]
fn unknown_and_missing_fields_are_refused_by_name() {
    let e = refused(&EXAMPLE.replace("slots = 4", "slots = 4\ncolour = \"red\""));
    assert!(e.contains("colour"), "{e}");
    let e = refused(&EXAMPLE.replace("grid_unit_m = 0.05\n", ""));
    assert!(e.contains("grid_unit_m"), "{e}");
    let e = refused(&EXAMPLE.replace("serial = \"sim-conveyor\"\n", ""));
    assert!(e.contains("serial"), "{e}");
}

#[test]
fn non_orthonormal_rotations_and_bad_sizes_are_refused() {
    let e = refused(&EXAMPLE.replacen(
        "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
        "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 1.0]]",
        1,
    ));
    assert!(
        e.contains("bin.pose.rotation") && e.contains("orthonormal"),
        "{e}"
    );
    let e = refused(&EXAMPLE.replace("size_cells = [10, 10, 10]", "size_cells = [10, 0, 10]"));
    assert!(e.contains("bin.size_cells[1]"), "{e}");
    let e = refused(&EXAMPLE.replace("fx = 446.80277311912806", "fx = -1.0"));
    assert!(e.contains("conveyor_camera.intrinsics.fx"), "{e}");
}

#[test]
fn other_versions_are_refused() {
    match CalibrationFile::from_toml_str(&EXAMPLE.replace("version = 1", "version = 2")) {
        Err(CalibError::UnsupportedVersion {
            found: 2,
            expected: 1,
        }) => {}
        other => panic!("{other:?}"),
    }
}
