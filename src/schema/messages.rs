//! Message types: the Foxglove well-known schemas (from the `foxglove` crate) and our own, compiled from
//! `schemas/*.proto` at build time. Each comes with the schema record that describes it in an MCAP file.

pub use foxglove::messages::{
    CompressedImage, JointState, JointStates, Pose, PoseInFrame, PosesInFrame, Quaternion,
    RawImage, Timestamp, Vector3,
};

/// Our own messages (`package snakefarm`).
pub mod snakefarm {
    #![allow(clippy::pedantic, missing_docs)]
    include!(concat!(env!("OUT_DIR"), "/snakefarm.rs"));
}

/// The binary `FileDescriptorSet` of `schemas/*.proto`, including `google/protobuf/timestamp.proto`.
pub(crate) const SNAKEFARM_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/snakefarm_descriptor.bin"));

/// Schema name (fully qualified protobuf type) of [`snakefarm::GaitCommand`].
pub(crate) const GAIT_COMMAND_SCHEMA_NAME: &str = "snakefarm.GaitCommand";

/// Encoding strings of protobuf channels and schemas (MCAP well-known encodings).
pub(crate) const PROTOBUF_ENCODING: &str = "protobuf";

/// An MCAP schema record's three fields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaRecord {
    /// Fully qualified message name, e.g. `foxglove.RawImage`.
    pub name: String,
    /// Schema encoding (`protobuf`).
    pub encoding: String,
    /// A binary `FileDescriptorSet`.
    pub data: Vec<u8>,
}

/// The schema record of a Foxglove well-known message type.
#[must_use]
pub fn foxglove_schema<T: foxglove::Encode>() -> SchemaRecord {
    let schema = T::get_schema().expect("invariant: every foxglove well-known type has a schema");
    SchemaRecord {
        name: schema.name,
        encoding: schema.encoding,
        data: schema.data.into_owned(),
    }
}

/// The schema record of [`snakefarm::GaitCommand`].
#[must_use]
pub fn gait_command_schema() -> SchemaRecord {
    SchemaRecord {
        name: GAIT_COMMAND_SCHEMA_NAME.to_owned(),
        encoding: PROTOBUF_ENCODING.to_owned(),
        data: SNAKEFARM_DESCRIPTOR_SET.to_vec(),
    }
}

/// A Foxglove timestamp from nanoseconds.
#[must_use]
pub fn timestamp_from_ns(time_ns: u64) -> Timestamp {
    Timestamp::new(
        (time_ns / 1_000_000_000) as u32,
        (time_ns % 1_000_000_000) as u32,
    )
}

/// A quaternion for a rotation of `yaw_rad` about +z.
#[must_use]
pub fn quaternion_from_yaw(yaw_rad: f64) -> Quaternion {
    let half = 0.5 * yaw_rad;
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: half.sin(),
        w: half.cos(),
    }
}

/// The yaw (rotation about +z) of a quaternion, in (-pi, pi].
#[must_use]
pub(crate) fn yaw_from_quaternion(q: &Quaternion) -> f64 {
    // Standard z-y-x Euler extraction, yaw part.
    (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_syntax_is_refused_before_prost_reflect_sees_it() {
        // prost-reflect 0.16 panics on this set (the fuzzer turned "proto3" into "proto4").
        let set = prost_types::FileDescriptorSet {
            file: vec![prost_types::FileDescriptorProto {
                name: Some("x.proto".into()),
                syntax: Some("proto4".into()),
                ..Default::default()
            }],
        };
        let bytes = prost::Message::encode_to_vec(&set);
        match decode_descriptor_set(&bytes) {
            Err(DescriptorSetError::UnknownSyntax { file, syntax }) => {
                assert_eq!((file.as_str(), syntax.as_str()), ("x.proto", "proto4"));
            }
            other => panic!("expected UnknownSyntax, got {other:?}"),
        }
        // The same file as proto3 decodes.
        let mut good = set;
        good.file[0].syntax = Some("proto3".into());
        assert!(decode_descriptor_set(&prost::Message::encode_to_vec(&good)).is_ok());
    }

    #[test]
    fn yaw_round_trips_through_quaternion() {
        for yaw in [-3.0, -1.0, 0.0, 0.5, 3.1] {
            let q = quaternion_from_yaw(yaw);
            assert!((yaw_from_quaternion(&q) - yaw).abs() < 1e-12, "{yaw}");
        }
    }

    #[test]
    fn schema_names_are_the_foxglove_ones() {
        assert_eq!(foxglove_schema::<RawImage>().name, "foxglove.RawImage");
        assert_eq!(
            foxglove_schema::<PoseInFrame>().name,
            "foxglove.PoseInFrame"
        );
        assert_eq!(
            foxglove_schema::<JointStates>().name,
            "foxglove.JointStates"
        );
        assert_eq!(gait_command_schema().name, GAIT_COMMAND_SCHEMA_NAME);
    }
}

/// A schema's FileDescriptorSet that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DescriptorSetError {
    #[error(transparent)]
    Invalid(#[from] prost_reflect::DescriptorError),
    #[error("the descriptor set is malformed (prost-reflect panicked while decoding it)")]
    Malformed,
    #[error("file {file:?} of the descriptor set has the unknown syntax {syntax:?}")]
    UnknownSyntax { file: String, syntax: String },
}

/// Decodes a FileDescriptorSet found in a file. prost-reflect 0.16 panics on some malformed sets (an index out
/// of bounds while it builds its error, found by fuzzing `cat`): a file whose `syntax` is neither `proto2` nor
/// `proto3` makes it label the error with a file it has not added yet. Such sets are refused before
/// prost-reflect sees them; any other panic is caught and reported as a bad schema, so no input makes a verb
/// panic (the fuzzer's panic hook aborts even on a caught panic, which is how the second case was found).
pub(crate) fn decode_descriptor_set(
    bytes: &[u8],
) -> Result<prost_reflect::DescriptorPool, DescriptorSetError> {
    if let Ok(set) = <prost_types::FileDescriptorSet as prost::Message>::decode(bytes)
        && let Some(file) = set.file.iter().find(|f| {
            f.syntax
                .as_deref()
                .is_some_and(|s| s != "proto2" && s != "proto3")
        })
    {
        return Err(DescriptorSetError::UnknownSyntax {
            file: file.name().to_owned(),
            syntax: file.syntax().to_owned(),
        });
    }
    std::panic::catch_unwind(|| prost_reflect::DescriptorPool::decode(bytes))
        .map_err(|_| DescriptorSetError::Malformed)?
        .map_err(DescriptorSetError::from)
}
