//! RTDE field types and values, and their big-endian wire encoding.

use super::RtdeError;

/// The wire type of one RTDE field, as named in recipe replies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FieldType {
    Bool,
    Uint8,
    Uint32,
    Uint64,
    Int32,
    Double,
    Vector3d,
    Vector6d,
    Vector6Int32,
    Vector6Uint32,
}

impl FieldType {
    /// Every field type, in the order of the RTDE guide.
    pub const ALL: [FieldType; 10] = [
        FieldType::Bool,
        FieldType::Uint8,
        FieldType::Uint32,
        FieldType::Uint64,
        FieldType::Int32,
        FieldType::Double,
        FieldType::Vector3d,
        FieldType::Vector6d,
        FieldType::Vector6Int32,
        FieldType::Vector6Uint32,
    ];

    /// Size of one value of this type on the wire, in bytes.
    pub const fn size(self) -> usize {
        match self {
            FieldType::Bool | FieldType::Uint8 => 1,
            FieldType::Uint32 | FieldType::Int32 => 4,
            FieldType::Uint64 | FieldType::Double => 8,
            FieldType::Vector3d | FieldType::Vector6Int32 | FieldType::Vector6Uint32 => 24,
            FieldType::Vector6d => 48,
        }
    }

    /// The name the controller uses for this type in setup replies.
    pub const fn name(self) -> &'static str {
        match self {
            FieldType::Bool => "BOOL",
            FieldType::Uint8 => "UINT8",
            FieldType::Uint32 => "UINT32",
            FieldType::Uint64 => "UINT64",
            FieldType::Int32 => "INT32",
            FieldType::Double => "DOUBLE",
            FieldType::Vector3d => "VECTOR3D",
            FieldType::Vector6d => "VECTOR6D",
            FieldType::Vector6Int32 => "VECTOR6INT32",
            FieldType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// Parses a type name from a setup reply; `NOT_FOUND` and `IN_USE` are not types.
    pub fn from_name(name: &str) -> Option<FieldType> {
        FieldType::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// One decoded field value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Uint64(u64),
    Int32(i32),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// The wire type of this value.
    pub const fn field_type(&self) -> FieldType {
        match self {
            Value::Bool(_) => FieldType::Bool,
            Value::Uint8(_) => FieldType::Uint8,
            Value::Uint32(_) => FieldType::Uint32,
            Value::Uint64(_) => FieldType::Uint64,
            Value::Int32(_) => FieldType::Int32,
            Value::Double(_) => FieldType::Double,
            Value::Vector3d(_) => FieldType::Vector3d,
            Value::Vector6d(_) => FieldType::Vector6d,
            Value::Vector6Int32(_) => FieldType::Vector6Int32,
            Value::Vector6Uint32(_) => FieldType::Vector6Uint32,
        }
    }

    /// The zero value of a type.
    pub const fn zero(t: FieldType) -> Value {
        match t {
            FieldType::Bool => Value::Bool(false),
            FieldType::Uint8 => Value::Uint8(0),
            FieldType::Uint32 => Value::Uint32(0),
            FieldType::Uint64 => Value::Uint64(0),
            FieldType::Int32 => Value::Int32(0),
            FieldType::Double => Value::Double(0.0),
            FieldType::Vector3d => Value::Vector3d([0.0; 3]),
            FieldType::Vector6d => Value::Vector6d([0.0; 6]),
            FieldType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            FieldType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }

    /// Writes the value at the start of `out`; returns the bytes written.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, RtdeError> {
        let n = self.field_type().size();
        let out = out
            .get_mut(..n)
            .ok_or(RtdeError::BufferTooSmall { needed: n })?;
        match *self {
            Value::Bool(b) => out[0] = u8::from(b),
            Value::Uint8(v) => out[0] = v,
            Value::Uint32(v) => out.copy_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.copy_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.copy_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.copy_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => put_f64s(out, &v),
            Value::Vector6d(v) => put_f64s(out, &v),
            Value::Vector6Int32(v) => {
                for (chunk, x) in out.chunks_exact_mut(4).zip(v) {
                    chunk.copy_from_slice(&x.to_be_bytes());
                }
            }
            Value::Vector6Uint32(v) => {
                for (chunk, x) in out.chunks_exact_mut(4).zip(v) {
                    chunk.copy_from_slice(&x.to_be_bytes());
                }
            }
        }
        Ok(n)
    }

    /// Reads a value of type `t` from the start of `bytes`.
    pub fn decode(t: FieldType, bytes: &[u8]) -> Result<Value, RtdeError> {
        let b = bytes.get(..t.size()).ok_or(RtdeError::Truncated)?;
        Ok(match t {
            FieldType::Bool => Value::Bool(b[0] != 0),
            FieldType::Uint8 => Value::Uint8(b[0]),
            FieldType::Uint32 => Value::Uint32(be_u32(b)),
            FieldType::Uint64 => Value::Uint64(be_u64(b)),
            FieldType::Int32 => Value::Int32(be_u32(b) as i32),
            FieldType::Double => Value::Double(be_f64(b)),
            FieldType::Vector3d => Value::Vector3d(get_f64s(b)),
            FieldType::Vector6d => Value::Vector6d(get_f64s(b)),
            FieldType::Vector6Int32 => {
                let mut v = [0i32; 6];
                for (x, chunk) in v.iter_mut().zip(b.chunks_exact(4)) {
                    *x = be_u32(chunk) as i32;
                }
                Value::Vector6Int32(v)
            }
            FieldType::Vector6Uint32 => {
                let mut v = [0u32; 6];
                for (x, chunk) in v.iter_mut().zip(b.chunks_exact(4)) {
                    *x = be_u32(chunk);
                }
                Value::Vector6Uint32(v)
            }
        })
    }
}

fn put_f64s(out: &mut [u8], v: &[f64]) {
    for (chunk, x) in out.chunks_exact_mut(8).zip(v) {
        chunk.copy_from_slice(&x.to_be_bytes());
    }
}

fn get_f64s<const N: usize>(b: &[u8]) -> [f64; N] {
    let mut v = [0.0; N];
    for (x, chunk) in v.iter_mut().zip(b.chunks_exact(8)) {
        *x = be_f64(chunk);
    }
    v
}

/// Big-endian u32 from the first four bytes (callers check the length).
pub(crate) fn be_u32(b: &[u8]) -> u32 {
    u32::from_be_bytes([b[0], b[1], b[2], b[3]])
}

/// Big-endian u64 from the first eight bytes (callers check the length).
pub(crate) fn be_u64(b: &[u8]) -> u64 {
    u64::from_be_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
}

/// Big-endian f64 from the first eight bytes (callers check the length).
pub(crate) fn be_f64(b: &[u8]) -> f64 {
    f64::from_bits(be_u64(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: FieldType) -> Value {
        match t {
            FieldType::Bool => Value::Bool(true),
            FieldType::Uint8 => Value::Uint8(0xA5),
            FieldType::Uint32 => Value::Uint32(0xDEAD_BEEF),
            FieldType::Uint64 => Value::Uint64(0x0102_0304_0506_0708),
            FieldType::Int32 => Value::Int32(-123_456),
            FieldType::Double => Value::Double(-1.5e-3),
            FieldType::Vector3d => Value::Vector3d([1.0, -2.0, 3.25]),
            FieldType::Vector6d => Value::Vector6d([0.1, 0.2, 0.3, -0.4, 0.5, -0.6]),
            FieldType::Vector6Int32 => Value::Vector6Int32([1, -2, 3, -4, 5, i32::MIN]),
            FieldType::Vector6Uint32 => Value::Vector6Uint32([1, 2, 3, 4, 5, u32::MAX]),
        }
    }

    #[test]
    fn every_type_round_trips_with_its_size() {
        for t in FieldType::ALL {
            let v = sample(t);
            let mut buf = [0u8; 64];
            let n = v.encode(&mut buf).unwrap();
            assert_eq!(n, t.size(), "{t:?}");
            assert_eq!(Value::decode(t, &buf[..n]).unwrap(), v);
            assert_eq!(FieldType::from_name(t.name()), Some(t));
        }
    }

    #[test]
    fn golden_bytes() {
        let mut buf = [0u8; 64];
        Value::Int32(-2).encode(&mut buf).unwrap();
        assert_eq!(&buf[..4], &[0xFF, 0xFF, 0xFF, 0xFE]);
        Value::Double(1.0).encode(&mut buf).unwrap();
        assert_eq!(&buf[..8], &[0x3F, 0xF0, 0, 0, 0, 0, 0, 0]);
        Value::Uint64(1 << 17).encode(&mut buf).unwrap();
        assert_eq!(&buf[..8], &[0, 0, 0, 0, 0, 0x02, 0, 0]);
        let n = Value::Vector6Uint32([1, 0, 0, 0, 0, 2])
            .encode(&mut buf)
            .unwrap();
        assert_eq!(
            &buf[..n],
            &[0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2]
        );
    }

    #[test]
    fn short_input_is_an_error() {
        for t in FieldType::ALL {
            let buf = vec![0u8; t.size() - 1];
            assert!(matches!(Value::decode(t, &buf), Err(RtdeError::Truncated)));
        }
        assert!(FieldType::from_name("NOT_FOUND").is_none());
        let mut small = [0u8; 3];
        assert!(Value::Double(0.0).encode(&mut small).is_err());
    }
}
