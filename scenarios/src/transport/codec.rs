//! The wire format of every message: a versioned envelope around a serde value.
//!
//! An envelope is [`MAGIC`] (4 bytes), [`WIRE_VERSION`] (2 bytes, little-endian), then the
//! value in [postcard](https://docs.rs/postcard)'s compact binary format (varint integers,
//! length-prefixed strings and sequences, `f64` as its 8 IEEE-754 bytes little-endian, so
//! every bit pattern, NaN payloads included, comes back as it went). A reader refuses what
//! is not one of ours, of another version, cut short, or not a value of the expected type,
//! each with its own [`CodecError`] (a faulty or foreign message is logged and dropped by the
//! caller, never a panic).

use serde::Serialize;
use serde::de::DeserializeOwned;

/// The first bytes of every envelope.
pub const MAGIC: [u8; 4] = *b"WMSG";

/// The version of the messages' layout. Raise it whenever a wire type changes shape; a
/// reader accepts only its own.
pub const WIRE_VERSION: u16 = 1;

/// Bytes before the value: [`MAGIC`] and [`WIRE_VERSION`].
const HEADER_LEN: usize = MAGIC.len() + 2;

/// Why bytes are not a message (or a value cannot be one).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CodecError {
    /// Not one of our envelopes: the bytes do not start with [`MAGIC`].
    #[error("codec: foreign message (starts with {found:02x?}, not {MAGIC:02x?})")]
    Foreign {
        /// The first bytes found (at most as many as [`MAGIC`] has).
        found: Vec<u8>,
    },
    /// One of ours, of another [`WIRE_VERSION`].
    #[error("codec: wire version {found}, expected {expected}")]
    WrongVersion {
        /// The version in the message.
        found: u16,
        /// [`WIRE_VERSION`].
        expected: u16,
    },
    /// The message ends before its value does.
    #[error("codec: truncated message ({len} bytes)")]
    Truncated {
        /// How many bytes there were.
        len: usize,
    },
    /// A whole envelope whose content is not a value of the expected type.
    #[error("codec: malformed message: {reason}")]
    Malformed {
        /// What did not fit.
        reason: String,
    },
    /// The value cannot be written in this format (a serde shape postcard does not support,
    /// such as a map or sequence of unknown length): a bug in a wire type, not bad input.
    #[error("codec: cannot encode: {reason}")]
    Unencodable {
        /// Why.
        reason: String,
    },
}

/// The envelope of `message`.
///
/// # Errors
/// [`CodecError::Unencodable`] when the type uses a serde shape postcard cannot write.
///
/// # Example
/// ```
/// use scenarios::transport::{decode, encode};
///
/// let bytes = encode(&("odometry".to_owned(), 0.5_f64)).unwrap();
/// let back: (String, f64) = decode(&bytes).unwrap();
/// assert_eq!(back, ("odometry".to_owned(), 0.5));
/// ```
pub fn encode<T: Serialize + ?Sized>(message: &T) -> Result<Vec<u8>, CodecError> {
    let mut bytes = Vec::with_capacity(HEADER_LEN + 32);
    bytes.extend_from_slice(&MAGIC);
    bytes.extend_from_slice(&WIRE_VERSION.to_le_bytes());
    postcard::to_extend(message, bytes).map_err(|error| CodecError::Unencodable {
        reason: error.to_string(),
    })
}

/// The value in the envelope `bytes`.
///
/// # Errors
/// [`CodecError::Foreign`], [`CodecError::WrongVersion`], [`CodecError::Truncated`] or
/// [`CodecError::Malformed`] (also when bytes are left over after the value).
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    let magic_len = bytes.len().min(MAGIC.len());
    if bytes[..magic_len] != MAGIC[..magic_len] {
        return Err(CodecError::Foreign {
            found: bytes[..magic_len].to_vec(),
        });
    }
    let truncated = CodecError::Truncated { len: bytes.len() };
    let Some((version, body)) = bytes
        .get(MAGIC.len()..HEADER_LEN)
        .zip(bytes.get(HEADER_LEN..))
    else {
        return Err(truncated);
    };
    let found = u16::from_le_bytes([version[0], version[1]]);
    if found != WIRE_VERSION {
        return Err(CodecError::WrongVersion {
            found,
            expected: WIRE_VERSION,
        });
    }
    match postcard::take_from_bytes::<T>(body) {
        Ok((value, [])) => Ok(value),
        Ok((_, rest)) => Err(CodecError::Malformed {
            reason: format!("{} bytes left over after the value", rest.len()),
        }),
        Err(postcard::Error::DeserializeUnexpectedEnd) => Err(truncated),
        Err(error) => Err(CodecError::Malformed {
            reason: error.to_string(),
        }),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, reason = "tests")]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use serde::Deserialize;

    /// The size of one sensor sample on the wire.
    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Sample {
        sensor: String,
        stamp_secs: f64,
        values: [f64; 7],
        valid: bool,
        kind: Kind,
    }

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    enum Kind {
        Odometry,
        Vicon { marker: u32 },
    }

    fn sample() -> Sample {
        Sample {
            sensor: "youbot_a/vicon".to_owned(),
            stamp_secs: 12.345,
            values: [0.0, -0.0, 1.0, f64::MIN_POSITIVE, 5e-324, 1e300, -2.5],
            valid: true,
            kind: Kind::Vicon { marker: 300 },
        }
    }

    #[test]
    fn the_envelope_is_magic_version_then_postcard_by_hand() {
        // postcard's format by hand: a u8 as itself, a String as varint length + UTF-8,
        // an f64 as its bits little-endian (1.0 = 0x3ff0_0000_0000_0000), u32 300 as the
        // varint ac 02.
        let bytes = encode(&(7_u8, "ab", 1.0_f64, 300_u32)).unwrap();
        let expected: Vec<u8> = [
            &b"WMSG"[..],
            &[1, 0],
            &[7, 2, b'a', b'b'],
            &[0, 0, 0, 0, 0, 0, 0xf0, 0x3f],
            &[0xac, 0x02],
        ]
        .concat();
        assert_eq!(bytes, expected);
    }

    #[test]
    fn f64_bits_round_trip_exactly() {
        let special = [
            f64::from_bits(0x7ff8_0000_dead_beef), // quiet NaN with a payload
            f64::from_bits(0x7ff0_0000_0000_0001), // signalling NaN
            f64::from_bits(0xfff8_0000_0000_0000), // negative NaN
            -0.0,
            0.0,
            f64::from_bits(1),                     // smallest subnormal
            f64::from_bits(0x000f_ffff_ffff_ffff), // largest subnormal
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            std::f64::consts::PI,
        ];
        let back: Vec<f64> = decode(&encode(&special[..]).unwrap()).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&special));
        let sample_back: Sample = decode(&encode(&sample()).unwrap()).unwrap();
        assert_eq!(bits(&sample_back.values), bits(&sample().values));
        assert_eq!(sample_back, sample());
    }

    #[test]
    fn a_message_cut_at_any_length_is_truncated() {
        let bytes = encode(&sample()).unwrap();
        for len in 0..bytes.len() {
            assert_eq!(
                decode::<Sample>(&bytes[..len]),
                Err(CodecError::Truncated { len }),
                "cut at {len} of {}",
                bytes.len()
            );
        }
    }

    #[test]
    fn garbage_is_foreign() {
        assert_eq!(
            decode::<Sample>(b"hello, world"),
            Err(CodecError::Foreign {
                found: b"hell".to_vec()
            })
        );
        assert_eq!(
            decode::<Sample>(b"WX"),
            Err(CodecError::Foreign {
                found: b"WX".to_vec()
            })
        );
        let mut rng = rand::rngs::StdRng::seed_from_u64(18);
        for _ in 0..100 {
            let len = rng.random_range(1..64);
            let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            if bytes[0] == MAGIC[0] {
                bytes[0] = !MAGIC[0];
            }
            assert!(
                matches!(decode::<Sample>(&bytes), Err(CodecError::Foreign { .. })),
                "{bytes:02x?}"
            );
        }
    }

    #[test]
    fn another_wire_version_is_refused_with_both_versions() {
        let mut bytes = encode(&sample()).unwrap();
        for found in [0_u16, WIRE_VERSION + 1, 0x0100] {
            bytes[4..6].copy_from_slice(&found.to_le_bytes());
            assert_eq!(
                decode::<Sample>(&bytes),
                Err(CodecError::WrongVersion {
                    found,
                    expected: WIRE_VERSION
                })
            );
        }
    }

    #[test]
    fn a_whole_envelope_with_a_bad_value_is_malformed() {
        let good = encode(&sample()).unwrap();
        // The bool `valid` sits after the sensor id (1 + 14 bytes), the stamp and the values.
        let valid_at = HEADER_LEN + 1 + 14 + 8 + 7 * 8;
        assert_eq!(good[valid_at], 1);
        let mut bad_bool = good.clone();
        bad_bool[valid_at] = 2;
        // The enum's variant index right after it: 1 (Vicon); 9 is no variant.
        let mut bad_variant = good.clone();
        assert_eq!(bad_variant[valid_at + 1], 1);
        bad_variant[valid_at + 1] = 9;
        let mut left_over = good.clone();
        left_over.push(0);
        let mut bad_utf8 = good;
        bad_utf8[HEADER_LEN + 1] = 0xff;
        for bytes in [bad_bool, bad_variant, left_over, bad_utf8] {
            assert!(
                matches!(decode::<Sample>(&bytes), Err(CodecError::Malformed { .. })),
                "{:?}",
                decode::<Sample>(&bytes)
            );
        }
    }

    #[test]
    fn a_value_postcard_cannot_write_is_an_error_not_a_panic() {
        /// A sequence whose length serde does not know up front.
        struct Unsized;
        impl Serialize for Unsized {
            fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                use serde::ser::SerializeSeq;
                serializer.serialize_seq(None)?.end()
            }
        }
        assert!(matches!(
            encode(&Unsized),
            Err(CodecError::Unencodable { .. })
        ));
    }
}
