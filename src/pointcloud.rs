//! Point clouds for guided initialization (paper Fig. 3, 8): PLY (ascii and binary, with
//! `ply-rs-bw`) and PCD (ascii, binary, binary_compressed, with `pcd-rs`), in metres, in
//! the readings' frame; voxel under-sampling as the paper does.

use std::collections::BTreeMap;
use std::path::Path;

/// A loaded cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud {
    pub points: Vec<[f64; 3]>,
    /// Points without a return (NaN) in an organized cloud, dropped.
    pub dropped_nan: usize,
}

impl PointCloud {
    /// Bounding box `(min, max)` of the points.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        for p in &self.points {
            for d in 0..3 {
                min[d] = min[d].min(p[d]);
                max[d] = max[d].max(p[d]);
            }
        }
        (min, max)
    }
}

/// Clouds with more points than this are refused: a guided prior needs surfaces, not a
/// survey-grade scan, and 50 M points already take 1.2 GB.
pub const MAX_POINTS: usize = 50_000_000;

/// Load a cloud by its extension (`.ply`, `.pcd`). Errors say what is wrong, without the
/// file name (the caller names the file).
pub fn load(path: &Path) -> Result<PointCloud, String> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if !path.exists() {
        return Err("no such file".into());
    }
    let cloud = match ext.as_str() {
        "ply" => load_ply(path)?,
        "pcd" => load_pcd(path)?,
        other => {
            return Err(format!(
                "unknown point cloud format `.{other}` (PLY or PCD expected)"
            ));
        }
    };
    if cloud.points.is_empty() {
        return Err(if cloud.dropped_nan > 0 {
            format!("no valid point ({} NaN points dropped)", cloud.dropped_nan)
        } else {
            "the cloud has no points".into()
        });
    }
    Ok(cloud)
}

/// Keep finite points. NaNs are the convention for "no return" in organized clouds (a depth
/// image, `HEIGHT > 1`) and are dropped; anywhere else a NaN is a corrupt file.
fn collect(
    raw: impl Iterator<Item = Result<[f64; 3], String>>,
    organized: bool,
) -> Result<PointCloud, String> {
    let mut points = Vec::new();
    let mut dropped_nan = 0;
    for (i, p) in raw.enumerate() {
        let p = p?;
        if p.iter().all(|v| v.is_finite()) {
            if points.len() >= MAX_POINTS {
                return Err(format!("more than {MAX_POINTS} points"));
            }
            points.push(p);
        } else if organized {
            dropped_nan += 1;
        } else {
            return Err(format!(
                "point {} is not finite ({:?}); only organized clouds may mark missing returns with NaN",
                i + 1,
                p
            ));
        }
    }
    Ok(PointCloud {
        points,
        dropped_nan,
    })
}

fn load_ply(path: &Path) -> Result<PointCloud, String> {
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::{DefaultElement, Property};
    let file = std::fs::File::open(path).map_err(|e| format!("cannot open: {e}"))?;
    let mut reader = std::io::BufReader::new(file);
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut reader)
        .map_err(|e| format!("bad PLY: {e}"))?;
    let vertices = ply
        .payload
        .get("vertex")
        .ok_or("bad PLY: no `vertex` element")?;
    let coord = |e: &DefaultElement, k: &str| -> Result<f64, String> {
        match e.get(k) {
            Some(Property::Float(v)) => Ok(f64::from(*v)),
            Some(Property::Double(v)) => Ok(*v),
            Some(Property::Int(v)) => Ok(f64::from(*v)),
            Some(Property::Short(v)) => Ok(f64::from(*v)),
            Some(other) => Err(format!("bad PLY: vertex `{k}` is {other:?}, not a number")),
            None => Err(format!("bad PLY: vertices have no `{k}`")),
        }
    };
    collect(
        vertices
            .iter()
            .map(|e| Ok([coord(e, "x")?, coord(e, "y")?, coord(e, "z")?])),
        false,
    )
}

fn load_pcd(path: &Path) -> Result<PointCloud, String> {
    let reader = pcd_rs::DynReader::open(path).map_err(|e| format!("bad PCD: {e}"))?;
    let organized = reader.meta().height > 1;
    collect(
        reader.map(|r| {
            let r = r.map_err(|e| format!("bad PCD record: {e}"))?;
            let p: [f64; 3] = r
                .to_xyz::<f64>()
                .or_else(|| r.to_xyz::<f32>().map(|p| p.map(f64::from)))
                .ok_or("bad PCD: no x y z fields")?;
            Ok(p)
        }),
        organized,
    )
}

/// One point per occupied voxel of side `voxel_m` (the centroid of its points), in voxel
/// order: surfaces sampled evenly however densely the scanner saw them.
pub fn voxel_downsample(points: &[[f64; 3]], voxel_m: f64) -> Vec<[f64; 3]> {
    let mut cells: BTreeMap<(i64, i64, i64), ([f64; 3], usize)> = BTreeMap::new();
    for p in points {
        let key = (
            (p[0] / voxel_m).floor() as i64,
            (p[1] / voxel_m).floor() as i64,
            (p[2] / voxel_m).floor() as i64,
        );
        let e = cells.entry(key).or_insert(([0.0; 3], 0));
        for (sum, v) in e.0.iter_mut().zip(p) {
            *sum += v;
        }
        e.1 += 1;
    }
    cells
        .values()
        .map(|(s, n)| [s[0] / *n as f64, s[1] / *n as f64, s[2] / *n as f64])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shared(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("missions")
            .join(name)
    }

    #[test]
    fn the_office_ply_loads_with_its_16729_points() {
        let c = load(&shared("office1_xyz_voxel5cm.ply")).unwrap();
        assert_eq!(c.points.len(), 16_729);
        assert_eq!(c.dropped_nan, 0);
        let (min, max) = c.bounds();
        assert!(min[2] > 1.8 && max[2] < 5.4, "{min:?} {max:?}");
    }

    #[test]
    fn a_binary_compressed_organized_pcd_loads_without_its_nan_returns() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/five_people.pcd");
        let c = load(&path).unwrap();
        assert_eq!(c.points.len() + c.dropped_nan, 640 * 480);
        assert_eq!(c.dropped_nan, 68_125);
    }

    #[test]
    fn ascii_pcd_and_binary_ply_load_too() {
        let dir = tempfile::tempdir().unwrap();
        let pcd = dir.path().join("a.pcd");
        std::fs::write(
            &pcd,
            "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n",
        )
        .unwrap();
        assert_eq!(
            load(&pcd).unwrap().points,
            vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
        );
        let ply = dir.path().join("b.ply");
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        for v in [1.5f32, -2.0, 0.25] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(&ply, bytes).unwrap();
        assert_eq!(load(&ply).unwrap().points, vec![[1.5, -2.0, 0.25]]);
    }

    #[test]
    fn bad_clouds_say_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("none.ply");
        assert!(load(&missing).unwrap_err().contains("no such file"));
        let xyz = dir.path().join("a.xyz");
        std::fs::write(&xyz, "1 2 3\n").unwrap();
        assert!(
            load(&xyz)
                .unwrap_err()
                .contains("unknown point cloud format")
        );
        let empty = dir.path().join("e.ply");
        std::fs::write(
            &empty,
            "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        )
        .unwrap();
        assert!(load(&empty).unwrap_err().contains("no points"));
        let nan = dir.path().join("n.ply");
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        for v in [1.0f32, 2.0, 3.0, f32::NAN, 0.0, 0.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(&nan, bytes).unwrap();
        let e = load(&nan).unwrap_err();
        assert!(e.contains("point 2") && e.contains("not finite"), "{e}");
        let garbage = dir.path().join("g.pcd");
        std::fs::write(&garbage, "not a pcd").unwrap();
        assert!(load(&garbage).unwrap_err().contains("bad PCD"));
    }

    #[test]
    fn voxel_downsampling_keeps_one_centroid_per_voxel() {
        let pts = [[0.01, 0.01, 0.01], [0.03, 0.01, 0.01], [0.5, 0.5, 0.5]];
        let v = voxel_downsample(&pts, 0.1);
        assert_eq!(v.len(), 2);
        assert!((v[0][0] - 0.02).abs() < 1e-12);
    }
}
