//! A raw depth recording format of our own, for tests and tools that run without librealsense.
//!
//! Layout (little-endian): magic `b"CELLZ16\0"`, `u32 width`, `u32 height`, `f32 depth units
//! (metres per count)`, `u32 frame count`, then each frame as `width * height` `u16` counts.

use std::io::{Read, Write};

use thiserror::Error;

pub const MAGIC: &[u8; 8] = b"CELLZ16\0";

#[derive(Debug, Error)]
pub enum DumpError {
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    #[error("not a CELLZ16 depth dump (bad magic)")]
    BadMagic,
    #[error("bad header: {0}")]
    BadHeader(String),
}

/// Frames of one depth recording.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthRecording {
    pub width: u32,
    pub height: u32,
    pub depth_units_m: f32,
    pub frames: Vec<Vec<u16>>,
}

impl DepthRecording {
    pub fn write_to(&self, w: &mut impl Write) -> Result<(), DumpError> {
        let n = self.width as usize * self.height as usize;
        w.write_all(MAGIC)?;
        w.write_all(&self.width.to_le_bytes())?;
        w.write_all(&self.height.to_le_bytes())?;
        w.write_all(&self.depth_units_m.to_le_bytes())?;
        let count = u32::try_from(self.frames.len())
            .map_err(|_| DumpError::BadHeader("too many frames".into()))?;
        w.write_all(&count.to_le_bytes())?;
        let mut buf = Vec::with_capacity(n * 2);
        for f in &self.frames {
            if f.len() != n {
                return Err(DumpError::BadHeader(format!(
                    "frame of {} pixels in a {}×{} recording",
                    f.len(),
                    self.width,
                    self.height
                )));
            }
            buf.clear();
            for p in f {
                buf.extend_from_slice(&p.to_le_bytes());
            }
            w.write_all(&buf)?;
        }
        Ok(())
    }

    pub fn read_from(r: &mut impl Read) -> Result<Self, DumpError> {
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic)?;
        if &magic != MAGIC {
            return Err(DumpError::BadMagic);
        }
        let mut b4 = [0u8; 4];
        let mut next = |r: &mut dyn Read| -> Result<[u8; 4], DumpError> {
            r.read_exact(&mut b4)?;
            Ok(b4)
        };
        let width = u32::from_le_bytes(next(r)?);
        let height = u32::from_le_bytes(next(r)?);
        let depth_units_m = f32::from_le_bytes(next(r)?);
        let count = u32::from_le_bytes(next(r)?);
        if width == 0 || height == 0 || width > 8192 || height > 8192 {
            return Err(DumpError::BadHeader(format!("size {width}×{height}")));
        }
        if !(depth_units_m.is_finite() && depth_units_m > 0.0) {
            return Err(DumpError::BadHeader(format!("depth units {depth_units_m}")));
        }
        if count > 100_000 {
            return Err(DumpError::BadHeader(format!("{count} frames")));
        }
        let n = width as usize * height as usize;
        let mut frames = Vec::new();
        let mut bytes = Vec::new();
        for _ in 0..count {
            // Read as the bytes come (not a buffer of the header's size up front): a short file
            // that claims large frames costs no more memory than its own length.
            bytes.clear();
            let got = (&mut *r).take(n as u64 * 2).read_to_end(&mut bytes)?;
            if got != n * 2 {
                return Err(DumpError::Io(std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    format!("a frame of {} bytes ends after {got}", n * 2),
                )));
            }
            frames.push(
                bytes
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect(),
            );
        }
        Ok(DepthRecording {
            width,
            height,
            depth_units_m,
            frames,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let rec = DepthRecording {
            width: 3,
            height: 2,
            depth_units_m: 0.001,
            frames: vec![vec![1, 2, 3, 4, 5, 6], vec![0, 0, 0, 65535, 7, 8]],
        };
        let mut buf = Vec::new();
        rec.write_to(&mut buf).unwrap();
        assert_eq!(DepthRecording::read_from(&mut buf.as_slice()).unwrap(), rec);
        assert!(DepthRecording::read_from(&mut &buf[..buf.len() - 1]).is_err());
        let mut bad = buf.clone();
        bad[0] = b'X';
        assert!(matches!(
            DepthRecording::read_from(&mut bad.as_slice()),
            Err(DumpError::BadMagic)
        ));
    }
}
