//! RTDE protocol v2 packages: header, every package type in both directions.
//!
//! A package is `u16 size` (header included), `u8 type`, payload, all big-endian. The same type
//! byte carries a request from the client and a reply from the controller, so decoding needs the
//! direction. Decoding borrows from the input; encoding writes into a caller's buffer.

use super::field::{be_f64, be_u32};
use super::RtdeError;

/// Bytes of the package header.
pub const HEADER_LEN: usize = 3;
/// The protocol version this codec speaks.
pub const PROTOCOL_VERSION: u16 = 2;

/// Package type bytes.
pub mod kind {
    pub const REQUEST_PROTOCOL_VERSION: u8 = b'V';
    pub const GET_URCONTROL_VERSION: u8 = b'v';
    pub const TEXT_MESSAGE: u8 = b'M';
    pub const DATA_PACKAGE: u8 = b'U';
    pub const SETUP_OUTPUTS: u8 = b'O';
    pub const SETUP_INPUTS: u8 = b'I';
    pub const START: u8 = b'S';
    pub const PAUSE: u8 = b'P';
}

/// Who sent a package.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Client to controller (requests and input data).
    ToController,
    /// Controller to client (replies, output data, messages).
    FromController,
}

/// Severity of a text message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageLevel {
    Exception,
    Error,
    Warning,
    Info,
}

impl MessageLevel {
    pub const fn to_u8(self) -> u8 {
        match self {
            MessageLevel::Exception => 0,
            MessageLevel::Error => 1,
            MessageLevel::Warning => 2,
            MessageLevel::Info => 3,
        }
    }
    pub fn from_u8(v: u8) -> Result<Self, RtdeError> {
        Ok(match v {
            0 => MessageLevel::Exception,
            1 => MessageLevel::Error,
            2 => MessageLevel::Warning,
            3 => MessageLevel::Info,
            other => return Err(RtdeError::BadField("message level", u32::from(other))),
        })
    }
}

/// The controller's software version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerVersion {
    pub major: u32,
    pub minor: u32,
    pub bugfix: u32,
    pub build: u32,
}

impl ControllerVersion {
    /// The fastest RTDE output rate this controller serves (UR's RTDE guide: CB-series 1-125
    /// Hz, e-Series, software 5.x and later, up to 500 Hz).
    pub fn max_frequency(&self) -> f64 {
        if self.major >= 5 {
            500.0
        } else {
            125.0
        }
    }
}

/// One RTDE package, borrowing its strings and data payload.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Package<'a> {
    /// `V` request: the protocol version the client wants.
    RequestProtocolVersion { version: u16 },
    /// `V` reply.
    ProtocolVersionReply { accepted: bool },
    /// `v` request.
    GetControllerVersion,
    /// `v` reply.
    ControllerVersion(ControllerVersion),
    /// `M`, either direction.
    TextMessage {
        message: &'a str,
        source: &'a str,
        level: MessageLevel,
    },
    /// `U`, either direction: recipe id and the raw field bytes.
    Data { recipe_id: u8, payload: &'a [u8] },
    /// `O` request: frequency and comma-separated names (a trailing comma is tolerated).
    SetupOutputs { frequency: f64, names: &'a str },
    /// `O` reply: recipe id (0 when invalid) and comma-separated types.
    SetupOutputsReply { recipe_id: u8, types: &'a str },
    /// `I` request: comma-separated names.
    SetupInputs { names: &'a str },
    /// `I` reply.
    SetupInputsReply { recipe_id: u8, types: &'a str },
    /// `S` request.
    Start,
    /// `S` reply.
    StartReply { accepted: bool },
    /// `P` request.
    Pause,
    /// `P` reply.
    PauseReply { accepted: bool },
}

impl<'a> Package<'a> {
    /// The package type byte.
    pub const fn kind(&self) -> u8 {
        match self {
            Package::RequestProtocolVersion { .. } | Package::ProtocolVersionReply { .. } => {
                kind::REQUEST_PROTOCOL_VERSION
            }
            Package::GetControllerVersion | Package::ControllerVersion(_) => {
                kind::GET_URCONTROL_VERSION
            }
            Package::TextMessage { .. } => kind::TEXT_MESSAGE,
            Package::Data { .. } => kind::DATA_PACKAGE,
            Package::SetupOutputs { .. } | Package::SetupOutputsReply { .. } => kind::SETUP_OUTPUTS,
            Package::SetupInputs { .. } | Package::SetupInputsReply { .. } => kind::SETUP_INPUTS,
            Package::Start | Package::StartReply { .. } => kind::START,
            Package::Pause | Package::PauseReply { .. } => kind::PAUSE,
        }
    }

    /// Decodes one whole package (header included) sent in direction `dir`.
    pub fn decode(bytes: &'a [u8], dir: Direction) -> Result<Package<'a>, RtdeError> {
        let (kind_byte, payload) = split_header(bytes)?;
        let mut r = Reader { b: payload };
        let p = match (kind_byte, dir) {
            (kind::REQUEST_PROTOCOL_VERSION, Direction::ToController) => {
                Package::RequestProtocolVersion { version: r.u16()? }
            }
            (kind::REQUEST_PROTOCOL_VERSION, Direction::FromController) => {
                Package::ProtocolVersionReply {
                    accepted: r.bool()?,
                }
            }
            (kind::GET_URCONTROL_VERSION, Direction::ToController) => Package::GetControllerVersion,
            (kind::GET_URCONTROL_VERSION, Direction::FromController) => {
                Package::ControllerVersion(ControllerVersion {
                    major: r.u32()?,
                    minor: r.u32()?,
                    bugfix: r.u32()?,
                    build: r.u32()?,
                })
            }
            (kind::TEXT_MESSAGE, _) => {
                let n = usize::from(r.u8()?);
                let message = r.str(n)?;
                let n = usize::from(r.u8()?);
                let source = r.str(n)?;
                let level = MessageLevel::from_u8(r.u8()?)?;
                Package::TextMessage {
                    message,
                    source,
                    level,
                }
            }
            (kind::DATA_PACKAGE, _) => {
                let recipe_id = r.u8()?;
                let payload = r.rest();
                Package::Data { recipe_id, payload }
            }
            (kind::SETUP_OUTPUTS, Direction::ToController) => {
                let frequency = r.f64()?;
                Package::SetupOutputs {
                    frequency,
                    names: r.rest_str()?,
                }
            }
            (kind::SETUP_OUTPUTS, Direction::FromController) => {
                let recipe_id = r.u8()?;
                Package::SetupOutputsReply {
                    recipe_id,
                    types: r.rest_str()?,
                }
            }
            (kind::SETUP_INPUTS, Direction::ToController) => Package::SetupInputs {
                names: r.rest_str()?,
            },
            (kind::SETUP_INPUTS, Direction::FromController) => {
                let recipe_id = r.u8()?;
                Package::SetupInputsReply {
                    recipe_id,
                    types: r.rest_str()?,
                }
            }
            (kind::START, Direction::ToController) => Package::Start,
            (kind::START, Direction::FromController) => Package::StartReply {
                accepted: r.bool()?,
            },
            (kind::PAUSE, Direction::ToController) => Package::Pause,
            (kind::PAUSE, Direction::FromController) => Package::PauseReply {
                accepted: r.bool()?,
            },
            (other, _) => return Err(RtdeError::UnknownPackageType(other)),
        };
        if !r.b.is_empty() {
            return Err(RtdeError::TrailingBytes(r.b.len()));
        }
        Ok(p)
    }

    /// Encodes the package, header included, at the start of `out`; returns its length.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, RtdeError> {
        let mut w = Writer {
            b: out,
            n: HEADER_LEN,
        };
        if w.b.len() < HEADER_LEN {
            return Err(RtdeError::BufferTooSmall { needed: HEADER_LEN });
        }
        match *self {
            Package::RequestProtocolVersion { version } => w.put(&version.to_be_bytes())?,
            Package::ProtocolVersionReply { accepted }
            | Package::StartReply { accepted }
            | Package::PauseReply { accepted } => w.put(&[u8::from(accepted)])?,
            Package::GetControllerVersion | Package::Start | Package::Pause => {}
            Package::ControllerVersion(v) => {
                for x in [v.major, v.minor, v.bugfix, v.build] {
                    w.put(&x.to_be_bytes())?;
                }
            }
            Package::TextMessage {
                message,
                source,
                level,
            } => {
                let m = u8::try_from(message.len()).map_err(|_| RtdeError::TooLong)?;
                let s = u8::try_from(source.len()).map_err(|_| RtdeError::TooLong)?;
                w.put(&[m])?;
                w.put(message.as_bytes())?;
                w.put(&[s])?;
                w.put(source.as_bytes())?;
                w.put(&[level.to_u8()])?;
            }
            Package::Data { recipe_id, payload } => {
                w.put(&[recipe_id])?;
                w.put(payload)?;
            }
            Package::SetupOutputs { frequency, names } => {
                w.put(&frequency.to_be_bytes())?;
                w.put(names.as_bytes())?;
            }
            Package::SetupOutputsReply { recipe_id, types }
            | Package::SetupInputsReply { recipe_id, types } => {
                w.put(&[recipe_id])?;
                w.put(types.as_bytes())?;
            }
            Package::SetupInputs { names } => w.put(names.as_bytes())?,
        }
        let n = w.n;
        write_header(out, n, self.kind())?;
        Ok(n)
    }
}

/// Writes a header for a package of `len` bytes (header included) and type `kind`.
pub fn write_header(out: &mut [u8], len: usize, kind: u8) -> Result<(), RtdeError> {
    let size = u16::try_from(len).map_err(|_| RtdeError::TooLong)?;
    let h = out
        .get_mut(..HEADER_LEN)
        .ok_or(RtdeError::BufferTooSmall { needed: HEADER_LEN })?;
    h[..2].copy_from_slice(&size.to_be_bytes());
    h[2] = kind;
    Ok(())
}

/// Reads the declared size of a package from its first two bytes.
pub fn declared_len(header: &[u8]) -> Result<usize, RtdeError> {
    let b = header.get(..HEADER_LEN).ok_or(RtdeError::Truncated)?;
    let n = usize::from(u16::from_be_bytes([b[0], b[1]]));
    if n < HEADER_LEN {
        return Err(RtdeError::BadSize(n));
    }
    Ok(n)
}

fn split_header(bytes: &[u8]) -> Result<(u8, &[u8]), RtdeError> {
    let n = declared_len(bytes)?;
    if n != bytes.len() {
        if n > bytes.len() {
            return Err(RtdeError::Truncated);
        }
        return Err(RtdeError::TrailingBytes(bytes.len() - n));
    }
    Ok((bytes[2], &bytes[HEADER_LEN..]))
}

/// Splits a comma-separated list, skipping empty items (trailing comma tolerated).
pub fn split_list(list: &str) -> impl Iterator<Item = &str> {
    list.split(',').map(str::trim).filter(|s| !s.is_empty())
}

struct Reader<'a> {
    b: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], RtdeError> {
        if self.b.len() < n {
            return Err(RtdeError::Truncated);
        }
        let (head, tail) = self.b.split_at(n);
        self.b = tail;
        Ok(head)
    }
    fn u8(&mut self) -> Result<u8, RtdeError> {
        Ok(self.take(1)?[0])
    }
    fn bool(&mut self) -> Result<bool, RtdeError> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            other => Err(RtdeError::BadField("boolean", u32::from(other))),
        }
    }
    fn u16(&mut self) -> Result<u16, RtdeError> {
        let b = self.take(2)?;
        Ok(u16::from_be_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, RtdeError> {
        Ok(be_u32(self.take(4)?))
    }
    fn f64(&mut self) -> Result<f64, RtdeError> {
        Ok(be_f64(self.take(8)?))
    }
    fn str(&mut self, n: usize) -> Result<&'a str, RtdeError> {
        std::str::from_utf8(self.take(n)?).map_err(|_| RtdeError::NotUtf8)
    }
    fn rest(&mut self) -> &'a [u8] {
        std::mem::take(&mut self.b)
    }
    fn rest_str(&mut self) -> Result<&'a str, RtdeError> {
        std::str::from_utf8(self.rest()).map_err(|_| RtdeError::NotUtf8)
    }
}

struct Writer<'a> {
    b: &'a mut [u8],
    n: usize,
}

impl Writer<'_> {
    fn put(&mut self, bytes: &[u8]) -> Result<(), RtdeError> {
        let end = self.n + bytes.len();
        let dst = self
            .b
            .get_mut(self.n..end)
            .ok_or(RtdeError::BufferTooSmall { needed: end })?;
        dst.copy_from_slice(bytes);
        self.n = end;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(p: Package<'_>, dir: Direction, golden: &[u8]) {
        let mut buf = [0u8; 256];
        let n = p.encode(&mut buf).unwrap();
        assert_eq!(&buf[..n], golden, "{p:?}");
        assert_eq!(Package::decode(golden, dir).unwrap(), p);
    }

    #[test]
    fn golden_vectors_of_every_package_type() {
        use Direction::*;
        round_trip(
            Package::RequestProtocolVersion { version: 2 },
            ToController,
            &[0, 5, b'V', 0, 2],
        );
        round_trip(
            Package::ProtocolVersionReply { accepted: true },
            FromController,
            &[0, 4, b'V', 1],
        );
        round_trip(Package::GetControllerVersion, ToController, &[0, 3, b'v']);
        round_trip(
            Package::ControllerVersion(ControllerVersion {
                major: 5,
                minor: 11,
                bugfix: 1,
                build: 108318,
            }),
            FromController,
            &[
                0, 19, b'v', 0, 0, 0, 5, 0, 0, 0, 11, 0, 0, 0, 1, 0, 1, 0xA7, 0x1E,
            ],
        );
        round_trip(
            Package::TextMessage {
                message: "hi",
                source: "sim",
                level: MessageLevel::Warning,
            },
            FromController,
            &[0, 11, b'M', 2, b'h', b'i', 3, b's', b'i', b'm', 2],
        );
        round_trip(
            Package::Data {
                recipe_id: 1,
                payload: &[0xAB, 0xCD],
            },
            FromController,
            &[0, 6, b'U', 1, 0xAB, 0xCD],
        );
        round_trip(
            Package::SetupOutputs {
                frequency: 125.0,
                names: "a,b",
            },
            ToController,
            &[
                0, 14, b'O', 0x40, 0x5F, 0x40, 0, 0, 0, 0, 0, b'a', b',', b'b',
            ],
        );
        round_trip(
            Package::SetupOutputsReply {
                recipe_id: 1,
                types: "DOUBLE",
            },
            FromController,
            &[0, 10, b'O', 1, b'D', b'O', b'U', b'B', b'L', b'E'],
        );
        round_trip(
            Package::SetupInputs { names: "x" },
            ToController,
            &[0, 4, b'I', b'x'],
        );
        round_trip(
            Package::SetupInputsReply {
                recipe_id: 0,
                types: "IN_USE",
            },
            FromController,
            &[0, 10, b'I', 0, b'I', b'N', b'_', b'U', b'S', b'E'],
        );
        round_trip(Package::Start, ToController, &[0, 3, b'S']);
        round_trip(
            Package::StartReply { accepted: true },
            FromController,
            &[0, 4, b'S', 1],
        );
        round_trip(Package::Pause, ToController, &[0, 3, b'P']);
        round_trip(
            Package::PauseReply { accepted: false },
            FromController,
            &[0, 4, b'P', 0],
        );
    }

    #[test]
    fn malformed_packages_are_typed_errors() {
        use Direction::*;
        assert!(matches!(
            Package::decode(&[0], FromController),
            Err(RtdeError::Truncated)
        ));
        assert!(matches!(
            Package::decode(&[0, 2, b'S'], FromController),
            Err(RtdeError::BadSize(2))
        ));
        assert!(matches!(
            Package::decode(&[0, 9, b'S', 1], FromController),
            Err(RtdeError::Truncated)
        ));
        assert!(matches!(
            Package::decode(&[0, 3, b'S', 1], FromController),
            Err(RtdeError::TrailingBytes(1))
        ));
        assert!(matches!(
            Package::decode(&[0, 3, b'Z'], FromController),
            Err(RtdeError::UnknownPackageType(b'Z'))
        ));
        assert!(matches!(
            Package::decode(&[0, 4, b'S', 7], FromController),
            Err(RtdeError::BadField(..))
        ));
        assert!(matches!(
            Package::decode(&[0, 5, b'S', 1, 0], FromController),
            Err(RtdeError::TrailingBytes(1))
        ));
        assert!(matches!(
            Package::decode(&[0, 5, b'I', 0xFF, 0xFE], ToController),
            Err(RtdeError::NotUtf8)
        ));
        assert!(matches!(
            Package::decode(&[0, 6, b'M', 9, b'a', 0], FromController),
            Err(RtdeError::Truncated)
        ));
        let mut small = [0u8; 4];
        assert!(Package::SetupInputs { names: "abc" }
            .encode(&mut small)
            .is_err());
    }

    #[test]
    fn list_split_tolerates_trailing_comma() {
        let v: Vec<&str> = split_list("timestamp,actual_q,").collect();
        assert_eq!(v, ["timestamp", "actual_q"]);
    }
}
