//! Recording writer: the frames of one episode (state + rendered image) → one MCAP file with zstd chunks (or
//! uncompressed ones for frames zstd cannot shrink: [`ChunkCompression`]),
//! Foxglove protobuf schemas, our `snakefarm.GaitCommand`, full summary/indexes/statistics and a metadata record.

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};

use image::ImageEncoder as _;
use serde::{Deserialize, Serialize};

use crate::schema::frame::FrameState;
use crate::schema::messages::{
    self, CompressedImage, JointState, JointStates, Pose, PoseInFrame, PosesInFrame, RawImage,
    Vector3, snakefarm::GaitCommand as GaitCommandMsg,
};
use crate::schema::topics::{CAMERA_FRAME_ID, EPISODE_METADATA_NAME, Topic, WORLD_FRAME_ID};

/// How camera frames are stored in the MCAP file.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, PartialOrd, Ord, Hash,
)]
#[serde(rename_all = "lowercase")]
pub enum ImageEncoding {
    /// `foxglove.RawImage` with `rgb8` pixels: consecutive frames share the background, so zstd chunks make
    /// them smaller and cheaper than PNG.
    #[default]
    Raw,
    /// `foxglove.CompressedImage` with `png` data: each frame stands alone.
    Png,
}

impl ImageEncoding {
    /// The `--image-encoding` spelling.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            ImageEncoding::Raw => "raw",
            ImageEncoding::Png => "png",
        }
    }
}

/// Options of the MCAP container, part of the generation config (they change the bytes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct McapOptions {
    /// How camera frames are stored.
    pub image_encoding: ImageEncoding,
    /// zstd level of the chunks (1..=19).
    pub zstd_level: u32,
    /// Target uncompressed chunk size in bytes.
    pub chunk_size_bytes: u64,
}

impl Default for McapOptions {
    fn default() -> Self {
        Self {
            image_encoding: ImageEncoding::Raw,
            zstd_level: 1,
            chunk_size_bytes: 1024 * 1024,
        }
    }
}

/// How the chunks of an episode file are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChunkCompression {
    /// zstd at [`McapOptions::zstd_level`] (the default).
    Zstd,
    /// Uncompressed (an MCAP chunk with compression `""`): for frames that zstd cannot make much smaller, such
    /// as frames with sensor noise, where it would cost most of the CPU time of a frame for a few per cent.
    None,
}

/// zstd must keep at most this fraction of a sample's bytes for chunks of such frames to be compressed. On
/// noisy frames zstd level 1 costs 150–200 µs per 128×128 frame (as much as simulating, rendering and writing
/// it) and never saves that CPU time in the writes: it keeps 82–85 % of a frame with noise of 2–4 levels,
/// 42–58 % with 0.5–1.5 levels; with less noise (≈ 0.2 levels: 12 %) it is fast again and saves most of the
/// disk. The price is disk: a noisy episode's file is its raw frames (49 KB per 128×128 frame).
const WORTH_COMPRESSING_RATIO: f64 = 0.25;

impl ChunkCompression {
    /// Zstd when zstd at the options' level makes `sample` (a frame as it will be written) at most a quarter
    /// of its size, otherwise None. Deterministic: the same sample gives the same answer.
    #[must_use]
    pub fn for_sample(options: &McapOptions, sample: &[u8]) -> Self {
        let compressed = zstd::bulk::compress(sample, options.zstd_level as i32)
            .map_or(sample.len(), |c| c.len());
        if (compressed as f64) <= WORTH_COMPRESSING_RATIO * sample.len() as f64 {
            Self::Zstd
        } else {
            Self::None
        }
    }
}

/// Errors while writing an episode file.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("cannot write MCAP file {path}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error("cannot encode frame {frame_index} of {path} as PNG")]
    Png {
        path: PathBuf,
        frame_index: u64,
        #[source]
        source: image::ImageError,
    },
    #[error(
        "frame {frame_index} of {path} has {got} image bytes, expected {expected} ({width_px}x{height_px} rgb8)"
    )]
    ImageSize {
        path: PathBuf,
        frame_index: u64,
        got: usize,
        expected: usize,
        width_px: u32,
        height_px: u32,
    },
}

/// Channel ids of one episode file, in [`Topic::ALL`] order.
#[derive(Debug, Clone, Copy)]
struct Channels {
    camera: u16,
    head_pose: u16,
    link_poses: u16,
    joint_states: u16,
    command: u16,
}

/// Writes the frames of one episode to an MCAP file.
pub struct EpisodeWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    path: PathBuf,
    channels: Channels,
    encoding: ImageEncoding,
    width_px: u32,
    height_px: u32,
    joint_names: Vec<String>,
    sequence: u32,
    buf: Vec<u8>,
    png: Vec<u8>,
    /// Channels of the cameras added by [`EpisodeWriter::add_camera`]: (channel id, frame id).
    extra_cameras: Vec<(u16, String)>,
}

impl<W: Write + Seek> EpisodeWriter<W> {
    /// Starts a file: header, schemas, channels and the episode metadata record (`metadata` key → value).
    /// `path` is only used in error messages. Compression runs on the calling thread (farm workers must not
    /// spawn a zstd pool each).
    pub fn new(
        out: W,
        path: &Path,
        options: &McapOptions,
        metadata: BTreeMap<String, String>,
        width_px: u32,
        height_px: u32,
        joint_count: usize,
    ) -> Result<Self, WriteError> {
        Self::with_chunks(
            out,
            path,
            options,
            ChunkCompression::Zstd,
            metadata,
            width_px,
            height_px,
            joint_count,
        )
    }

    /// Like [`EpisodeWriter::new`], with the chunks stored as `chunks` says.
    pub fn with_chunks(
        out: W,
        path: &Path,
        options: &McapOptions,
        chunks: ChunkCompression,
        metadata: BTreeMap<String, String>,
        width_px: u32,
        height_px: u32,
        joint_count: usize,
    ) -> Result<Self, WriteError> {
        let err = |source| WriteError::Mcap {
            path: path.to_owned(),
            source,
        };
        let mut mcap = mcap::WriteOptions::new()
            .compression(match chunks {
                ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
                ChunkCompression::None => None,
            })
            .compression_level(options.zstd_level)
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size_bytes))
            // Each chunk is put together in memory and written once: the output is written front to back
            // (never rewritten in place), so the farm hashes it as it goes. The bytes are those of the
            // seeking writer.
            .disable_seeking(true)
            .profile("")
            .library(format!("snakefarm {}", env!("CARGO_PKG_VERSION")))
            .create(out)
            .map_err(err)?;
        let mut add = |topic: Topic, schema: messages::SchemaRecord| -> Result<u16, WriteError> {
            let schema_id = mcap
                .add_schema(&schema.name, &schema.encoding, &schema.data)
                .map_err(err)?;
            mcap.add_channel(
                schema_id,
                topic.name(),
                messages::PROTOBUF_ENCODING,
                &BTreeMap::new(),
            )
            .map_err(err)
        };
        let camera_schema = match options.image_encoding {
            ImageEncoding::Raw => messages::foxglove_schema::<RawImage>(),
            ImageEncoding::Png => messages::foxglove_schema::<CompressedImage>(),
        };
        let channels = Channels {
            camera: add(Topic::Camera, camera_schema)?,
            head_pose: add(Topic::HeadPose, messages::foxglove_schema::<PoseInFrame>())?,
            link_poses: add(
                Topic::LinkPoses,
                messages::foxglove_schema::<PosesInFrame>(),
            )?,
            joint_states: add(
                Topic::JointStates,
                messages::foxglove_schema::<JointStates>(),
            )?,
            command: add(Topic::Command, messages::gait_command_schema())?,
        };
        mcap.write_metadata(&mcap::records::Metadata {
            name: EPISODE_METADATA_NAME.to_owned(),
            metadata,
        })
        .map_err(err)?;
        Ok(Self {
            mcap,
            path: path.to_owned(),
            channels,
            encoding: options.image_encoding,
            width_px,
            height_px,
            joint_names: (0..joint_count).map(|i| format!("joint_{i}")).collect(),
            sequence: 0,
            buf: Vec::with_capacity(64 * 1024),
            png: Vec::with_capacity(16 * 1024),
            extra_cameras: Vec::new(),
        })
    }

    /// Adds one more camera on `topic` with the same message type and image size as `/camera/image`;
    /// returns its index for [`EpisodeWriter::write_camera_image`].
    pub fn add_camera(&mut self, topic: &str, frame_id: &str) -> Result<usize, WriteError> {
        let schema = match self.encoding {
            ImageEncoding::Raw => messages::foxglove_schema::<RawImage>(),
            ImageEncoding::Png => messages::foxglove_schema::<CompressedImage>(),
        };
        let err = |source| WriteError::Mcap {
            path: self.path.clone(),
            source,
        };
        let schema_id = self
            .mcap
            .add_schema(&schema.name, &schema.encoding, &schema.data)
            .map_err(err)?;
        let channel = self
            .mcap
            .add_channel(
                schema_id,
                topic,
                messages::PROTOBUF_ENCODING,
                &BTreeMap::new(),
            )
            .map_err(|source| WriteError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        self.extra_cameras.push((channel, frame_id.to_owned()));
        Ok(self.extra_cameras.len() - 1)
    }

    /// Writes one image of camera `camera` (an index from [`EpisodeWriter::add_camera`]) at `time_ns`.
    pub fn write_camera_image(
        &mut self,
        camera: usize,
        frame_index: u64,
        time_ns: u64,
        rgb: &[u8],
    ) -> Result<(), WriteError> {
        let (channel, frame_id) = self.extra_cameras[camera].clone();
        self.put_image(channel, &frame_id, frame_index, time_ns, rgb)
    }

    /// Writes one frame: the camera image (tightly packed rgb8 rows) and the state, all at `sim_time_ns`.
    pub(crate) fn write_frame(&mut self, state: &FrameState, rgb: &[u8]) -> Result<(), WriteError> {
        let time_ns = state.sim_time_ns;
        let timestamp = Some(messages::timestamp_from_ns(time_ns));
        self.put_image(
            self.channels.camera,
            CAMERA_FRAME_ID,
            state.frame_index,
            time_ns,
            rgb,
        )?;
        let pose = |p: &crate::schema::frame::Pose2| Pose {
            position: Some(Vector3 {
                x: p.x_m,
                y: p.y_m,
                z: 0.0,
            }),
            orientation: Some(messages::quaternion_from_yaw(p.yaw_rad)),
        };
        let head = PoseInFrame {
            timestamp,
            frame_id: WORLD_FRAME_ID.to_owned(),
            pose: Some(pose(&state.head())),
        };
        self.put(self.channels.head_pose, time_ns, &head)?;
        let links = PosesInFrame {
            timestamp,
            frame_id: WORLD_FRAME_ID.to_owned(),
            poses: state.links.iter().map(pose).collect(),
        };
        self.put(self.channels.link_poses, time_ns, &links)?;
        let joints = JointStates {
            timestamp,
            joints: self
                .joint_names
                .iter()
                .zip(&state.joint_angles_rad)
                .map(|(name, &angle)| JointState {
                    name: name.clone(),
                    position: Some(angle),
                    ..JointState::default()
                })
                .collect(),
        };
        self.put(self.channels.joint_states, time_ns, &joints)?;
        let c = &state.command;
        let command = GaitCommandMsg {
            timestamp: Some(prost_types::Timestamp {
                seconds: (time_ns / 1_000_000_000) as i64,
                nanos: (time_ns % 1_000_000_000) as i32,
            }),
            amplitude_rad: c.amplitude_rad,
            angular_frequency_rad_per_s: c.angular_frequency_rad_per_s,
            phase_lag_rad: c.phase_lag_rad,
            offset_rad: c.offset_rad,
            target_x_m: c.target_x_m,
            target_y_m: c.target_y_m,
            waypoint_index: c.waypoint_index,
            heading_error_rad: c.heading_error_rad,
        };
        self.put(self.channels.command, time_ns, &command)
    }

    /// Encodes one camera image (tightly packed rgb8 rows) as the file's image message type.
    fn put_image(
        &mut self,
        channel: u16,
        frame_id: &str,
        frame_index: u64,
        time_ns: u64,
        rgb: &[u8],
    ) -> Result<(), WriteError> {
        let expected = self.width_px as usize * self.height_px as usize * 3;
        if rgb.len() != expected {
            return Err(WriteError::ImageSize {
                path: self.path.clone(),
                frame_index,
                got: rgb.len(),
                expected,
                width_px: self.width_px,
                height_px: self.height_px,
            });
        }
        let timestamp = Some(messages::timestamp_from_ns(time_ns));
        match self.encoding {
            ImageEncoding::Raw => {
                let msg = RawImage {
                    timestamp,
                    frame_id: frame_id.to_owned(),
                    width: self.width_px,
                    height: self.height_px,
                    encoding: "rgb8".to_owned(),
                    step: self.width_px * 3,
                    data: prost::bytes::Bytes::copy_from_slice(rgb),
                };
                self.put(channel, time_ns, &msg)
            }
            ImageEncoding::Png => {
                self.png.clear();
                image::codecs::png::PngEncoder::new(&mut self.png)
                    .write_image(
                        rgb,
                        self.width_px,
                        self.height_px,
                        image::ExtendedColorType::Rgb8,
                    )
                    .map_err(|source| WriteError::Png {
                        path: self.path.clone(),
                        frame_index,
                        source,
                    })?;
                let msg = CompressedImage {
                    timestamp,
                    frame_id: frame_id.to_owned(),
                    data: prost::bytes::Bytes::copy_from_slice(&self.png),
                    format: "png".to_owned(),
                };
                self.put(channel, time_ns, &msg)
            }
        }
    }

    fn put(
        &mut self,
        channel_id: u16,
        time_ns: u64,
        msg: &impl prost::Message,
    ) -> Result<(), WriteError> {
        self.buf.clear();
        msg.encode(&mut self.buf)
            .expect("invariant: a Vec<u8> grows to fit any message");
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.mcap
            .write_to_known_channel(&header, &self.buf)
            .map_err(|source| WriteError::Mcap {
                path: self.path.clone(),
                source,
            })
    }

    /// Writes the summary (schemas, channels, statistics, chunk and metadata indexes) and the footer, and
    /// returns the underlying writer.
    pub fn finish(mut self) -> Result<W, WriteError> {
        self.mcap.finish().map_err(|source| WriteError::Mcap {
            path: self.path.clone(),
            source,
        })?;
        Ok(self.mcap.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_frames_are_compressed_and_noisy_ones_are_not() {
        let options = McapOptions::default();
        let flat: Vec<u8> = (0..128 * 128 * 3).map(|i| [90, 140, 60][i % 3]).collect();
        assert_eq!(
            ChunkCompression::for_sample(&options, &flat),
            ChunkCompression::Zstd
        );
        // The flat frame with noise of a few levels (from a fixed linear congruential generator).
        let noisy: Vec<u8> = flat
            .iter()
            .zip(crate::testing::noise_bytes(&mut 7, flat.len()))
            .map(|(&v, r)| v + (r >> 4) % 9 - 4)
            .collect();
        assert_eq!(
            ChunkCompression::for_sample(&options, &noisy),
            ChunkCompression::None
        );
    }
}
