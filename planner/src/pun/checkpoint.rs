//! Training checkpoints: the network, Adam's state and the run's counters in one file.
//!
//! Layout: the 8 bytes `PUNCKPT1`, a little-endian u64 header length, the JSON header
//! ([`Header`]), then the parameters, Adam's first and second moments as little-endian f32.

use serde::{Deserialize, Serialize};

use super::net::{Net, NetConfig};
use super::optim::Adam;
use super::train::Progress;

const MAGIC: &[u8; 8] = b"PUNCKPT1";

/// The JSON part of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub net: NetConfig,
    pub progress: Progress,
    pub adam_t: u64,
    /// The command line's settings, for checking that a resume continues the same run.
    pub run: serde_json::Value,
}

/// Errors of reading a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("cannot access checkpoint {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{0} is not a PUN checkpoint")]
    Magic(String),
    #[error("checkpoint {0} is truncated")]
    Truncated(String),
    #[error("checkpoint {path} has a bad header: {source}")]
    Header {
        path: String,
        source: serde_json::Error,
    },
}

/// A checkpoint's contents.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub header: Header,
    pub net: Net,
    pub adam: Adam,
}

impl Checkpoint {
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.header).unwrap_or_default();
        let mut out = Vec::with_capacity(16 + header.len() + 12 * self.net.params.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(header.len() as u64).to_le_bytes());
        out.extend_from_slice(&header);
        for v in [&self.net.params, &self.adam.m, &self.adam.v] {
            for x in v.iter() {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out
    }

    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Checkpoint, CheckpointError> {
        if bytes.len() < 16 || &bytes[..8] != MAGIC {
            return Err(CheckpointError::Magic(name.into()));
        }
        let mut len = [0u8; 8];
        len.copy_from_slice(&bytes[8..16]);
        let hlen = u64::from_le_bytes(len) as usize;
        let body = bytes
            .get(16..16usize.saturating_add(hlen))
            .ok_or_else(|| CheckpointError::Truncated(name.into()))?;
        let header: Header =
            serde_json::from_slice(body).map_err(|source| CheckpointError::Header {
                path: name.into(),
                source,
            })?;
        let n = header.net.n_params();
        let rest = &bytes[16 + hlen..];
        if rest.len() != 12 * n {
            return Err(CheckpointError::Truncated(name.into()));
        }
        let floats: Vec<f32> = rest
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let mut adam = Adam::new(n);
        adam.t = header.adam_t;
        adam.m.copy_from_slice(&floats[n..2 * n]);
        adam.v.copy_from_slice(&floats[2 * n..]);
        let net = Net {
            cfg: header.net.clone(),
            params: floats[..n].to_vec(),
        };
        Ok(Checkpoint { header, net, adam })
    }

    /// Writes atomically (temporary file, then rename).
    pub fn save(&self, path: &std::path::Path) -> Result<(), CheckpointError> {
        let io = |source| CheckpointError::Io {
            path: path.display().to_string(),
            source,
        };
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, self.to_bytes()).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    pub fn load(path: &std::path::Path) -> Result<Checkpoint, CheckpointError> {
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Checkpoint::from_bytes(&bytes, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_rejects_damage() {
        let cfg = NetConfig {
            obs_len: 5,
            hidden: [3, 3, 3, 3, 3],
            pack_actions: 2,
            unpack_actions: 2,
            conv: None,
            derived: 0,
        };
        let net = Net::new(cfg.clone(), 4);
        let mut adam = Adam::new(net.params.len());
        adam.t = 17;
        adam.m[0] = 0.25;
        let c = Checkpoint {
            header: Header {
                net: cfg,
                progress: Progress {
                    updates: 3,
                    ..Default::default()
                },
                adam_t: 17,
                run: serde_json::json!({"dataset": "data1"}),
            },
            net,
            adam,
        };
        let b = c.to_bytes();
        assert_eq!(Checkpoint::from_bytes(&b, "x").ok(), Some(c));
        assert!(matches!(
            Checkpoint::from_bytes(&b[..b.len() - 1], "x"),
            Err(CheckpointError::Truncated(_))
        ));
        assert!(matches!(
            Checkpoint::from_bytes(b"nonsense-bytes-here", "x"),
            Err(CheckpointError::Magic(_))
        ));
    }
}
