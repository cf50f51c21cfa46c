//! Inspect, decode: schema records + message bytes → decoded messages. Protobuf through the
//! `FileDescriptorSet` embedded in the schema (prost-reflect), JSON as is; image channels → frame size.

use std::collections::HashMap;

use prost_reflect::{DynamicMessage, MessageDescriptor};
use serde::Serialize;

/// Schema encoding and message encoding of protobuf channels.
pub(crate) const PROTOBUF: &str = "protobuf";
/// Message encoding of JSON channels.
pub const JSON: &str = "json";
/// Schema name of Foxglove raw images.
pub(crate) const RAW_IMAGE: &str = "foxglove.RawImage";
/// Schema name of Foxglove compressed images.
pub(crate) const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";

/// Why a message could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("schema {schema_id} ({name}) is not a valid FileDescriptorSet")]
    Descriptor {
        schema_id: u16,
        name: String,
        #[source]
        source: crate::schema::messages::DescriptorSetError,
    },
    #[error("schema {schema_id}: the descriptor set has no message type {name}")]
    MissingType { schema_id: u16, name: String },
    #[error("message does not decode as {name}")]
    Protobuf {
        name: String,
        #[source]
        source: prost::DecodeError,
    },
    #[error("message is not valid JSON")]
    Json(#[source] serde_json::Error),
}

/// A message decoded for output.
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub enum Decoded {
    Protobuf(DynamicMessage),
    Json(serde_json::Value),
}

/// Caches one message descriptor per schema id (a descriptor set is parsed once per file).
#[derive(Default)]
pub(crate) struct Decoder {
    descriptors: HashMap<u16, Result<MessageDescriptor, String>>,
}

impl Decoder {
    /// The descriptor of `schema`'s message type.
    pub fn descriptor(
        &mut self,
        schema: &mcap::Schema<'_>,
    ) -> Result<MessageDescriptor, DecodeError> {
        let entry = self
            .descriptors
            .entry(schema.id)
            .or_insert_with(|| descriptor_of(schema).map_err(|e| e.to_string()));
        match entry {
            Ok(d) => Ok(d.clone()),
            // Re-derive the typed error (cheap, only on the failure path).
            Err(_) => descriptor_of(schema),
        }
    }

    #[cfg(test)]
    /// Decodes `data` of a channel with `message_encoding` and `schema`; `Ok(None)` for encodings it does not
    /// know (the caller prints them as base64).
    pub fn decode(
        &mut self,
        message_encoding: &str,
        schema: Option<&mcap::Schema<'_>>,
        data: &[u8],
    ) -> Result<Option<Decoded>, DecodeError> {
        match (message_encoding, schema) {
            (PROTOBUF, Some(schema)) if schema.encoding == PROTOBUF => {
                let descriptor = self.descriptor(schema)?;
                let message = DynamicMessage::decode(descriptor, data).map_err(|source| {
                    DecodeError::Protobuf {
                        name: schema.name.clone(),
                        source,
                    }
                })?;
                Ok(Some(Decoded::Protobuf(message)))
            }
            (JSON, _) => serde_json::from_slice(data)
                .map(|v| Some(Decoded::Json(v)))
                .map_err(DecodeError::Json),
            _ => Ok(None),
        }
    }
}

/// The message descriptor of a protobuf schema (its `FileDescriptorSet` parsed).
pub fn descriptor_of(schema: &mcap::Schema<'_>) -> Result<MessageDescriptor, DecodeError> {
    let pool =
        crate::schema::messages::decode_descriptor_set(schema.data.as_ref()).map_err(|source| {
            DecodeError::Descriptor {
                schema_id: schema.id,
                name: schema.name.clone(),
                source,
            }
        })?;
    pool.get_message_by_name(&schema.name)
        .ok_or_else(|| DecodeError::MissingType {
            schema_id: schema.id,
            name: schema.name.clone(),
        })
}

/// Whether a schema is one of the Foxglove image types.
#[must_use]
pub(crate) fn is_image_schema(name: &str, encoding: &str) -> bool {
    encoding == PROTOBUF && (name == RAW_IMAGE || name == COMPRESSED_IMAGE)
}

/// What the first frame of an image channel says.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ImageInfo {
    pub width_px: Option<u32>,
    pub height_px: Option<u32>,
    /// `rgb8`, `mono8`, … for raw images; `png`, `jpeg`, … for compressed ones.
    pub encoding: String,
    /// Bytes per row (raw images).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step_bytes: Option<u32>,
    /// Bytes of pixel or compressed data in the first frame.
    pub data_bytes: u64,
}

/// Decodes the first frame of an image channel through its descriptor.
pub(crate) fn image_info(
    decoder: &mut Decoder,
    schema: &mcap::Schema<'_>,
    data: &[u8],
) -> Result<ImageInfo, DecodeError> {
    let descriptor = decoder.descriptor(schema)?;
    let message =
        DynamicMessage::decode(descriptor, data).map_err(|source| DecodeError::Protobuf {
            name: schema.name.clone(),
            source,
        })?;
    let u32_field = |name: &str| message.get_field_by_name(name).and_then(|v| v.as_u32());
    let str_field = |name: &str| {
        message
            .get_field_by_name(name)
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default()
    };
    let bytes = message
        .get_field_by_name("data")
        .and_then(|v| v.as_bytes().cloned())
        .unwrap_or_default();
    if schema.name == RAW_IMAGE {
        Ok(ImageInfo {
            width_px: u32_field("width"),
            height_px: u32_field("height"),
            encoding: str_field("encoding"),
            step_bytes: u32_field("step"),
            data_bytes: bytes.len() as u64,
        })
    } else {
        let dims = image::ImageReader::new(std::io::Cursor::new(bytes.as_ref()))
            .with_guessed_format()
            .ok()
            .and_then(|r| r.into_dimensions().ok());
        Ok(ImageInfo {
            width_px: dims.map(|d| d.0),
            height_px: dims.map(|d| d.1),
            encoding: str_field("format"),
            step_bytes: None,
            data_bytes: bytes.len() as u64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::messages::{RawImage, foxglove_schema};
    use prost::Message as _;

    fn schema_of(record: crate::schema::messages::SchemaRecord) -> mcap::Schema<'static> {
        mcap::Schema {
            id: 7,
            name: record.name,
            encoding: record.encoding,
            data: record.data.into(),
        }
    }

    #[test]
    fn raw_image_frame_size_comes_from_the_descriptor() {
        let schema = schema_of(foxglove_schema::<RawImage>());
        let msg = RawImage {
            width: 4,
            height: 3,
            encoding: "rgb8".into(),
            step: 12,
            data: vec![0u8; 36].into(),
            ..RawImage::default()
        };
        let info = image_info(&mut Decoder::default(), &schema, &msg.encode_to_vec()).unwrap();
        assert_eq!(
            info,
            ImageInfo {
                width_px: Some(4),
                height_px: Some(3),
                encoding: "rgb8".into(),
                step_bytes: Some(12),
                data_bytes: 36
            }
        );
    }

    #[test]
    fn json_and_unknown_encodings() {
        let mut d = Decoder::default();
        let v = d.decode(JSON, None, br#"{"a":1}"#).unwrap().unwrap();
        assert_eq!(serde_json::to_string(&v).unwrap(), r#"{"a":1}"#);
        assert!(d.decode("cdr", None, b"\x00\x01").unwrap().is_none());
        assert!(matches!(
            d.decode(JSON, None, b"{"),
            Err(DecodeError::Json(_))
        ));
    }

    #[test]
    fn a_bad_descriptor_is_an_error_not_a_panic() {
        let schema = mcap::Schema {
            id: 1,
            name: "x.Y".into(),
            encoding: PROTOBUF.into(),
            data: vec![0xff, 0xff, 0xff].into(),
        };
        assert!(
            Decoder::default()
                .decode(PROTOBUF, Some(&schema), b"")
                .is_err()
        );
    }
}
