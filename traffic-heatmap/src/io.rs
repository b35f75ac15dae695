//! The heat-map file format, version 1 (little-endian throughout):
//!
//! | offset | size | content |
//! |---|---|---|
//! | 0 | 8 | magic `TNHEATMP` |
//! | 8 | 4 | format version, `u32` (= 1) |
//! | 12 | 4 | header length `N`, `u32` |
//! | 16 | N | header, UTF-8 JSON: grid, kernel, decay, frame/stamp counts, layer order |
//! | 16+N | L·W·H·4 | each layer in header order, `W×H` `f32`, row-major (decay already applied) |
//! | end−8 | 8 | FNV-1a 64 hash of the layer bytes, `u64` |

use std::io::{BufReader, Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::heatmap::{GridGeometry, Kernel};
use crate::{HeatMap, HeatMapError, Layer};

/// First eight bytes of every heat-map file.
pub const HEATMAP_MAGIC: [u8; 8] = *b"TNHEATMP";
/// The format version this crate writes (and the only one it reads).
pub const HEATMAP_FORMAT_VERSION: u32 = 1;
/// Headers longer than this are refused as corrupt.
const MAX_HEADER_BYTES: u32 = 1 << 20;

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    satellite_size: [u32; 2],
    cell_size_px: f64,
    width_cells: usize,
    height_cells: usize,
    metres_per_pixel: Option<f64>,
    kernel_size: usize,
    sigma_cells: f64,
    decay_per_frame: Option<f64>,
    frames: u64,
    dropped: u64,
    layers: Vec<LayerHeader>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LayerHeader {
    name: String,
    stamps: u64,
}

/// FNV-1a, 64 bit: enough to catch truncation and bit rot, no dependency.
struct Fnv1a(u64);

impl Fnv1a {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

impl HeatMap {
    /// Writes the accumulator to `path` atomically (a temporary file in the same folder, then a
    /// rename), in the format described in this module's documentation.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), HeatMapError> {
        crate::atomic_write(path.as_ref(), |w| self.write_to(w))
    }

    /// Writes the accumulator to any writer (see [`HeatMap::save`] for files).
    pub fn write_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        let g = &self.geometry;
        let header = Header {
            satellite_size: g.satellite_size,
            cell_size_px: g.cell_size_px,
            width_cells: g.width_cells,
            height_cells: g.height_cells,
            metres_per_pixel: g.metres_per_pixel,
            kernel_size: self.kernel.size(),
            sigma_cells: self.kernel.sigma_cells(),
            decay_per_frame: self.decay_per_frame,
            frames: self.frames,
            dropped: self.dropped,
            layers: Layer::ALL
                .iter()
                .map(|l| LayerHeader {
                    name: l.name().to_string(),
                    stamps: self.stamps[l.index()],
                })
                .collect(),
        };
        let json = serde_json::to_vec(&header).map_err(std::io::Error::other)?;
        w.write_all(&HEATMAP_MAGIC)?;
        w.write_all(&HEATMAP_FORMAT_VERSION.to_le_bytes())?;
        w.write_all(&(json.len() as u32).to_le_bytes())?;
        w.write_all(&json)?;
        let mut hash = Fnv1a::new();
        let scale = self.scale as f32;
        let mut buf = Vec::with_capacity(g.width_cells * 4);
        for grid in &self.layers {
            for row in grid.chunks(g.width_cells) {
                buf.clear();
                for v in row {
                    buf.extend_from_slice(&(v * scale).to_le_bytes());
                }
                hash.update(&buf);
                w.write_all(&buf)?;
            }
        }
        w.write_all(&hash.0.to_le_bytes())
    }

    /// Reads an accumulator written by [`HeatMap::save`], to resume a long run.
    pub fn load(path: impl AsRef<Path>) -> Result<HeatMap, HeatMapError> {
        let path = path.as_ref();
        let file = std::fs::File::open(path).map_err(|source| HeatMapError::Io {
            action: "cannot open",
            path: path.to_path_buf(),
            source,
        })?;
        Self::read_from(&mut BufReader::new(file), path)
    }

    /// Reads an accumulator from any reader; `source` names it in error messages.
    pub fn read_from(r: &mut impl Read, source: &Path) -> Result<HeatMap, HeatMapError> {
        let bad = |reason: String| HeatMapError::BadFile {
            path: source.to_path_buf(),
            reason,
        };
        let read_err = |what: &str, e: std::io::Error| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                bad(format!("file ends inside the {what} (truncated?)"))
            } else {
                HeatMapError::Io {
                    action: "cannot read",
                    path: source.to_path_buf(),
                    source: e,
                }
            }
        };
        let mut fixed = [0u8; 16];
        r.read_exact(&mut fixed)
            .map_err(|e| read_err("file header", e))?;
        if fixed[..8] != HEATMAP_MAGIC {
            return Err(bad(
                "it does not start with the magic bytes TNHEATMP (wrong file?)".into(),
            ));
        }
        let version = u32::from_le_bytes([fixed[8], fixed[9], fixed[10], fixed[11]]);
        if version != HEATMAP_FORMAT_VERSION {
            return Err(bad(format!(
                "format version {version}, this build reads version {HEATMAP_FORMAT_VERSION}"
            )));
        }
        let header_len = u32::from_le_bytes([fixed[12], fixed[13], fixed[14], fixed[15]]);
        if header_len > MAX_HEADER_BYTES {
            return Err(bad(format!(
                "header length {header_len} bytes is implausible"
            )));
        }
        let mut json = vec![0u8; header_len as usize];
        r.read_exact(&mut json)
            .map_err(|e| read_err("JSON header", e))?;
        let h: Header = serde_json::from_slice(&json)
            .map_err(|e| bad(format!("header JSON is invalid: {e}")))?;

        let mut builder = HeatMap::builder(h.satellite_size[0], h.satellite_size[1])
            .cell_size_px(h.cell_size_px)
            .kernel_size(h.kernel_size)
            .sigma_cells(h.sigma_cells);
        if let Some(mpp) = h.metres_per_pixel {
            builder = builder.metres_per_pixel(mpp);
        }
        if let Some(d) = h.decay_per_frame {
            builder = builder.decay_per_frame(d);
        }
        let mut map = builder
            .build()
            .map_err(|e| bad(format!("header describes an invalid map: {e}")))?;
        let g: GridGeometry = map.geometry;
        if (g.width_cells, g.height_cells) != (h.width_cells, h.height_cells) {
            return Err(bad(format!(
                "header grid {}×{} does not match satellite size {}×{} at cell size {}",
                h.width_cells,
                h.height_cells,
                h.satellite_size[0],
                h.satellite_size[1],
                h.cell_size_px
            )));
        }
        map.kernel = Kernel::gaussian(h.kernel_size, h.sigma_cells)
            .map_err(|e| bad(format!("header kernel is invalid: {e}")))?;
        map.frames = h.frames;
        map.dropped = h.dropped;

        let mut seen = [false; Layer::COUNT];
        let mut hash = Fnv1a::new();
        let mut buf = vec![0u8; g.width_cells * 4];
        for lh in &h.layers {
            let layer = Layer::from_name(&lh.name)
                .ok_or_else(|| bad(format!("unknown layer {:?}", lh.name)))?;
            if std::mem::replace(&mut seen[layer.index()], true) {
                return Err(bad(format!("layer {:?} appears twice", lh.name)));
            }
            map.stamps[layer.index()] = lh.stamps;
            let grid = &mut map.layers[layer.index()];
            for row in grid.chunks_mut(g.width_cells) {
                r.read_exact(&mut buf)
                    .map_err(|e| read_err("layer data", e))?;
                hash.update(&buf);
                for (v, b) in row.iter_mut().zip(buf.chunks_exact(4)) {
                    *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                }
            }
        }
        let mut stored = [0u8; 8];
        r.read_exact(&mut stored)
            .map_err(|e| read_err("checksum", e))?;
        if u64::from_le_bytes(stored) != hash.0 {
            return Err(bad(
                "checksum mismatch: the layer data is corrupt; use another copy".into(),
            ));
        }
        let mut extra = [0u8; 1];
        match r.read(&mut extra) {
            Ok(0) => {}
            Ok(_) => return Err(bad("unexpected bytes after the checksum".into())),
            Err(e) => return Err(read_err("end of file", e)),
        }
        Ok(map)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HeatSample;

    fn filled() -> HeatMap {
        let mut h = HeatMap::builder(64, 48)
            .metres_per_pixel(0.25)
            .decay_per_frame(0.9)
            .build()
            .unwrap();
        for f in 0..30 {
            let x = 2.0 + f as f64 * 2.0;
            h.add_frame(&[
                HeatSample::at_pixel(Layer::MovingVehicles, x, 10.0),
                HeatSample::at_metres(Layer::Pedestrians, 5.0, 5.0).weighted(0.5),
                HeatSample::at_pixel(Layer::CollisionRisk, 500.0, 5.0),
            ])
            .unwrap();
        }
        h
    }

    #[test]
    fn save_load_round_trip_is_exact_and_resumes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("heat.tnhm");
        let mut a = filled();
        a.save(&path).unwrap();
        let mut b = HeatMap::load(&path).unwrap();
        assert_eq!(b.frames(), 30);
        assert_eq!(b.dropped(), 30);
        assert_eq!(b.stamps(Layer::Pedestrians), 30);
        assert_eq!(b.decay_per_frame(), Some(0.9));
        assert_eq!(b.geometry(), a.geometry());
        for l in Layer::ALL {
            assert_eq!(a.values(l), b.values(l), "{l}");
        }
        // Resuming continues identically.
        let next = [HeatSample::at_pixel(Layer::Speeding, 7.0, 7.0)];
        a.add_frame(&next).unwrap();
        b.add_frame(&next).unwrap();
        let worst = a
            .values(Layer::MovingVehicles)
            .iter()
            .zip(b.values(Layer::MovingVehicles))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-6);
        // Only the target file is left in the folder.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn file_layout_matches_the_documentation() {
        let h = HeatMap::builder(3, 2).build().unwrap();
        let mut bytes = Vec::new();
        h.write_to(&mut bytes).unwrap();
        assert_eq!(&bytes[..8], b"TNHEATMP");
        assert_eq!(&bytes[8..12], &1u32.to_le_bytes());
        let n = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[16..16 + n]).unwrap();
        assert_eq!(header["width_cells"], 3);
        assert_eq!(header["layers"][4]["name"], "collision_risk");
        assert_eq!(bytes.len(), 16 + n + 5 * 3 * 2 * 4 + 8);
    }

    #[test]
    fn bad_files_give_clear_errors() {
        let mut good = Vec::new();
        filled().write_to(&mut good).unwrap();
        let p = Path::new("x.tnhm");
        let read = |bytes: &[u8]| {
            HeatMap::read_from(&mut &bytes[..], p)
                .unwrap_err()
                .to_string()
        };

        assert!(read(b"PNG....").contains("truncated"));
        let mut wrong_magic = good.clone();
        wrong_magic[0] = b'X';
        assert!(read(&wrong_magic).contains("magic"));
        let mut v2 = good.clone();
        v2[8] = 2;
        assert!(read(&v2).contains("format version 2"));
        assert!(read(&good[..good.len() - 100]).contains("truncated"));
        let mut flipped = good.clone();
        let mid = good.len() - 50;
        flipped[mid] ^= 0x40;
        assert!(read(&flipped).contains("checksum mismatch"));
        let mut longer = good.clone();
        longer.push(0);
        assert!(read(&longer).contains("after the checksum"));
        let mut bad_json = good.clone();
        bad_json[16] = b'[';
        let msg = read(&bad_json);
        assert!(
            msg.contains("header JSON is invalid") && msg.contains("x.tnhm"),
            "{msg}"
        );
        let missing = HeatMap::load("/nonexistent/dir/heat.tnhm").unwrap_err();
        assert!(
            missing
                .to_string()
                .contains("cannot open /nonexistent/dir/heat.tnhm")
        );
    }
}
