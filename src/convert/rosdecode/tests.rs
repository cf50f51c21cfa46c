//! Tests of the ROS extraction on hand-encoded CDR payloads (the integration tests read the rosbags-written
//! fixtures in `tests/fixtures/ros2/sensors/`).

use super::*;

/// A small CDR encoder (XCDR1, little- or big-endian, alignment from the end of the 4-byte header).
pub(crate) struct Cdr {
    pub(crate) buf: Vec<u8>,
    big: bool,
}

impl Cdr {
    pub(crate) fn new(big: bool) -> Cdr {
        Cdr {
            buf: vec![0, u8::from(!big), 0, 0],
            big,
        }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    fn put<const N: usize>(&mut self, le: [u8; N], be: [u8; N]) -> &mut Self {
        self.align(N);
        self.buf.extend_from_slice(if self.big { &be } else { &le });
        self
    }

    pub(crate) fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    pub(crate) fn u32(&mut self, v: u32) -> &mut Self {
        self.put(v.to_le_bytes(), v.to_be_bytes())
    }

    pub(crate) fn i32(&mut self, v: i32) -> &mut Self {
        self.put(v.to_le_bytes(), v.to_be_bytes())
    }

    pub(crate) fn f64(&mut self, v: f64) -> &mut Self {
        self.put(v.to_le_bytes(), v.to_be_bytes())
    }

    pub(crate) fn string(&mut self, s: &str) -> &mut Self {
        self.u32(u32::try_from(s.len() + 1).unwrap());
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    pub(crate) fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.u32(u32::try_from(b.len()).unwrap());
        self.buf.extend_from_slice(b);
        self
    }

    pub(crate) fn header(&mut self, sec: i32, nanosec: u32, frame: &str) -> &mut Self {
        self.i32(sec).u32(nanosec).string(frame)
    }
}

const SEP: &str =
    "\n================================================================================\n";

const IMAGE: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n\
    uint32 step\nuint8[] data\n";

const COMPRESSED: &str = "std_msgs/Header header\nstring format\nuint8[] data\n";

const JOINT_STATE: &str = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n";

fn tf_message() -> String {
    [
        "geometry_msgs/TransformStamped[] transforms",
        "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\nTransform transform",
        "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation",
        "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z",
        "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    ]
    .join(SEP)
}

fn channel(name: &str, text: &str, topic: &str, role: RosRole) -> Result<RosChannel, ConvertError> {
    let codec = Codec::new(name, "ros2msg", text.as_bytes(), "cdr").unwrap();
    RosChannel::new(Path::new("x.mcap"), topic, role, codec, None, &[])
}

fn pixels(enc: &str, w: u64, h: u64, step: u64, big: bool, data: &[u8]) -> Vec<u8> {
    rgb8_from_raw(enc, w, h, step, big, data.to_vec())
        .unwrap()
        .2
}

#[test]
fn every_raw_encoding_gives_rgb8_with_row_padding_skipped() {
    // 2x2, one byte of padding (0xEE) after each row.
    let rgb = [
        10, 20, 30, 40, 50, 60, 0xEE, 70, 80, 90, 100, 110, 120, 0xEE,
    ];
    let want = vec![10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120];
    assert_eq!(pixels("rgb8", 2, 2, 7, false, &rgb), want);
    let bgr = [
        30, 20, 10, 60, 50, 40, 0xEE, 90, 80, 70, 120, 110, 100, 0xEE,
    ];
    assert_eq!(pixels("bgr8", 2, 2, 7, false, &bgr), want);
    let rgba = [
        10, 20, 30, 1, 40, 50, 60, 2, 0xEE, 70, 80, 90, 3, 100, 110, 120, 4, 0xEE,
    ];
    assert_eq!(pixels("rgba8", 2, 2, 9, false, &rgba), want);
    let bgra = [
        30, 20, 10, 1, 60, 50, 40, 2, 0xEE, 90, 80, 70, 3, 120, 110, 100, 4, 0xEE,
    ];
    assert_eq!(pixels("bgra8", 2, 2, 9, false, &bgra), want);
    assert_eq!(
        pixels("mono8", 2, 1, 3, false, &[5, 250, 0xEE]),
        [5, 5, 5, 250, 250, 250]
    );
    // mono16 keeps the high byte, in the order is_bigendian says.
    let v: [u16; 2] = [0x1234, 0xABCD];
    let le: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    let be: Vec<u8> = v.iter().flat_map(|x| x.to_be_bytes()).collect();
    assert_eq!(
        pixels("mono16", 2, 1, 4, false, &le),
        [0x12, 0x12, 0x12, 0xAB, 0xAB, 0xAB]
    );
    assert_eq!(
        pixels("mono16", 2, 1, 4, true, &be),
        [0x12, 0x12, 0x12, 0xAB, 0xAB, 0xAB]
    );
    // Tightly packed rgb8 is handed on as it is.
    assert_eq!(pixels("rgb8", 1, 1, 3, false, &[1, 2, 3, 9]), [1, 2, 3]);
}

#[test]
fn bad_raw_images_are_errors_that_say_why() {
    let e = rgb8_from_raw("bayer_rggb8", 2, 2, 2, false, vec![0; 4]).unwrap_err();
    assert!(
        e.contains("\"bayer_rggb8\"") && e.contains(RAW_ENCODINGS),
        "{e}"
    );
    let e = rgb8_from_raw("rgb8", 2, 2, 6, false, vec![0; 11]).unwrap_err();
    assert!(e.contains("11 bytes for 2x2 rgb8 with step 6"), "{e}");
    assert!(rgb8_from_raw("rgb8", 2, 2, 5, false, vec![0; 20]).is_err());
    assert!(rgb8_from_raw("mono8", 0, 2, 0, false, vec![]).is_err());
    // Sizes a hostile message claims are checked against its bytes before anything is allocated.
    assert!(
        rgb8_from_raw(
            "rgb8",
            u64::from(u32::MAX),
            u64::from(u32::MAX),
            u64::MAX,
            false,
            vec![0; 8]
        )
        .is_err()
    );
    assert!(rgb8_from_raw("rgb8", 1 << 40, 1, 3 << 40, false, vec![0; 8]).is_err());
}

#[test]
fn an_image_message_decodes_in_either_byte_order() {
    for big in [false, true] {
        let mut d = channel("sensor_msgs/msg/Image", IMAGE, "/cam", RosRole::Image).unwrap();
        let mut c = Cdr::new(big);
        c.header(1_700_000_000, 25, "cam")
            .u32(1)
            .u32(2)
            .string("bgr8")
            .u8(0)
            .u32(7)
            .bytes(&[3, 2, 1, 6, 5, 4, 0xEE]);
        let got = d.decode(Path::new("x"), 5, &c.buf).unwrap().unwrap();
        assert_eq!(got.stamp_ns, Some(1_700_000_000_000_000_025));
        assert_eq!(
            got.value,
            Decoded::Image(ImageData::Rgb8 {
                width_px: 2,
                height_px: 1,
                pixels: vec![1, 2, 3, 4, 5, 6]
            })
        );
    }
    let mut d = channel("sensor_msgs/msg/Image", IMAGE, "/cam", RosRole::Image).unwrap();
    let mut c = Cdr::new(false);
    c.header(0, 0, "")
        .u32(1)
        .u32(1)
        .string("yuv422")
        .u8(0)
        .u32(2)
        .bytes(&[0, 0]);
    let e = d.decode(Path::new("x"), 5, &c.buf).unwrap_err().to_string();
    assert!(e.contains("\"yuv422\" is not supported"), "{e}");
    // A truncated payload is a decode error (skipped and counted by the caller), not a panic.
    let e = d.decode(Path::new("x"), 6, &c.buf[..9]).unwrap_err();
    assert!(
        matches!(e, ConvertError::DecodeRos { log_time_ns: 6, .. }),
        "{e}"
    );
}

#[test]
fn compressed_images_by_format() {
    assert_eq!(
        compressed("jpeg", vec![1]).unwrap(),
        ImageData::Jpeg(vec![1])
    );
    assert_eq!(
        compressed("rgb8; jpeg compressed bgr8", vec![1]).unwrap(),
        ImageData::Jpeg(vec![1])
    );
    assert_eq!(compressed("PNG", vec![2]).unwrap(), ImageData::Png(vec![2]));
    assert!(compressed("16UC1; compressedDepth png", vec![]).is_err());
    assert!(compressed("tiff", vec![]).unwrap_err().contains("\"tiff\""));
    let mut d = channel(
        "sensor_msgs/msg/CompressedImage",
        COMPRESSED,
        "/c",
        RosRole::Image,
    )
    .unwrap();
    let mut c = Cdr::new(false);
    c.header(1, 2, "").string("png").bytes(&[9, 8]);
    let got = d.decode(Path::new("x"), 0, &c.buf).unwrap().unwrap();
    assert_eq!(got.value, Decoded::Image(ImageData::Png(vec![9, 8])));
    assert_eq!(got.stamp_ns, Some(1_000_000_002));
}

fn tf(transforms: &[(&str, i32, f64, f64, f64)]) -> Vec<u8> {
    let mut c = Cdr::new(false);
    c.u32(u32::try_from(transforms.len()).unwrap());
    for &(child, sec, x, y, yaw) in transforms {
        c.header(sec, 0, "parent").string(child);
        c.f64(x).f64(y).f64(0.0);
        c.f64(0.0)
            .f64(0.0)
            .f64((yaw / 2.0).sin())
            .f64((yaw / 2.0).cos());
    }
    c.buf
}

#[test]
fn a_tf_message_gives_the_transform_to_the_child_frame_with_its_stamp() {
    let codec = Codec::new(
        "tf2_msgs/msg/TFMessage",
        "ros2msg",
        tf_message().as_bytes(),
        "cdr",
    )
    .unwrap();
    let mut d = RosChannel::new(
        Path::new("x"),
        "/tf",
        RosRole::Pose,
        codec.clone(),
        Some("gripper".into()),
        &[],
    )
    .unwrap();
    assert!(d.has_stamp() && !d.latched());
    let msg = tf(&[
        ("wrist", 1, 9.0, 9.0, 0.0),
        ("gripper", 2, 0.5, -0.25, 0.75),
    ]);
    let got = d.decode(Path::new("x"), 0, &msg).unwrap().unwrap();
    let Decoded::Poses(p) = got.value else {
        panic!("{got:?}")
    };
    assert!((p[0].x_m - 0.5).abs() < 1e-12 && (p[0].y_m + 0.25).abs() < 1e-12);
    assert!((p[0].yaw_rad - 0.75).abs() < 1e-12);
    assert_eq!(got.stamp_ns, Some(2_000_000_000));
    assert_eq!(
        d.decode(Path::new("x"), 0, &tf(&[("wrist", 1, 0.0, 0.0, 0.0)]))
            .unwrap(),
        None
    );
    assert_eq!(d.decode(Path::new("x"), 0, &tf(&[])).unwrap(), None);
    let s = RosChannel::new(
        Path::new("x"),
        "/tf_static",
        RosRole::Pose,
        codec,
        None,
        &[],
    )
    .unwrap();
    assert!(s.latched());
    assert_eq!(static_sibling("/tf").as_deref(), Some("/tf_static"));
    assert_eq!(
        static_sibling("/robot1/tf").as_deref(),
        Some("/robot1/tf_static")
    );
    assert_eq!(static_sibling("/pose"), None);
}

fn joint_state(names: &[&str], position: &[f64]) -> Vec<u8> {
    let mut c = Cdr::new(false);
    c.header(3, 0, "");
    c.u32(u32::try_from(names.len()).unwrap());
    for n in names {
        c.string(n);
    }
    c.u32(u32::try_from(position.len()).unwrap());
    for p in position {
        c.f64(*p);
    }
    c.u32(0).u32(0);
    c.buf
}

#[test]
fn joint_names_select_and_order_and_partial_messages_merge() {
    let codec = Codec::new(
        "sensor_msgs/msg/JointState",
        "ros2msg",
        JOINT_STATE.as_bytes(),
        "cdr",
    )
    .unwrap();
    let names = ["a".to_owned(), "c".to_owned()];
    let mut d = RosChannel::new(
        Path::new("x"),
        "/js",
        RosRole::Joints,
        codec.clone(),
        None,
        &names,
    )
    .unwrap();
    let joints =
        |d: &mut RosChannel, msg: &[u8]| d.decode(Path::new("x"), 0, msg).unwrap().map(|r| r.value);
    // Only `a` so far: nothing yet (the frames before it are dropped as no_state).
    assert_eq!(joints(&mut d, &joint_state(&["a", "b"], &[1.0, 2.0])), None);
    assert_eq!(
        joints(&mut d, &joint_state(&["c"], &[3.0])),
        Some(Decoded::Joints(vec![1.0, 3.0]))
    );
    assert_eq!(
        joints(&mut d, &joint_state(&["c", "b", "a"], &[6.0, 5.0, 4.0])),
        Some(Decoded::Joints(vec![4.0, 6.0]))
    );
    assert_eq!(d.missing_joints(), None);
    let mut d = RosChannel::new(
        Path::new("x"),
        "/js",
        RosRole::Joints,
        codec.clone(),
        None,
        &["a".to_owned(), "zz".to_owned()],
    )
    .unwrap();
    assert_eq!(joints(&mut d, &joint_state(&["b", "a"], &[1.0, 2.0])), None);
    assert_eq!(
        d.missing_joints(),
        Some(("zz".to_owned(), "a, b".to_owned()))
    );
    // Without names: every position in message order.
    let mut d = RosChannel::new(Path::new("x"), "/js", RosRole::Joints, codec, None, &[]).unwrap();
    assert_eq!(
        joints(&mut d, &joint_state(&["b", "a"], &[1.0, 2.0])),
        Some(Decoded::Joints(vec![1.0, 2.0]))
    );
}

#[test]
fn a_type_the_role_does_not_take_is_refused_naming_the_role() {
    let e = channel(
        "sensor_msgs/msg/JointState",
        JOINT_STATE,
        "/js",
        RosRole::Image,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("sensor_msgs/JointState") && e.contains("cannot be used as image"),
        "{e}"
    );
    // The right name but not the right fields.
    let e = channel(
        "sensor_msgs/msg/Image",
        "uint32 height\nuint32 width\n",
        "/c",
        RosRole::Image,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("has no field `encoding`"), "{e}");
}
