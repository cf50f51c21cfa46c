//! Fuzz target, differential: arbitrary bytes as a message of one of our schemas (first byte picks it) → the
//! direct protobuf → JSON path of `cat` must print exactly what prost-reflect prints whenever it runs, and
//! run only on bytes prost-reflect decodes and serializes.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use prost_reflect::{DynamicMessage, MessageDescriptor};
use snakefarm::inspect::decode::descriptor_of;
use snakefarm::inspect::protojson::Plan;
use snakefarm::schema::messages::{
    CompressedImage, JointStates, PoseInFrame, PosesInFrame, RawImage, SchemaRecord, foxglove_schema,
    gait_command_schema,
};

fn schemas() -> &'static [(MessageDescriptor, Plan)] {
    static SCHEMAS: OnceLock<Vec<(MessageDescriptor, Plan)>> = OnceLock::new();
    SCHEMAS.get_or_init(|| {
        let records: Vec<SchemaRecord> = vec![
            foxglove_schema::<RawImage>(),
            foxglove_schema::<CompressedImage>(),
            foxglove_schema::<PoseInFrame>(),
            foxglove_schema::<PosesInFrame>(),
            foxglove_schema::<JointStates>(),
            gait_command_schema(),
        ];
        records
            .into_iter()
            .map(|r| {
                let d = descriptor_of(&mcap::Schema {
                    id: 1,
                    name: r.name,
                    encoding: r.encoding,
                    data: r.data.into(),
                })
                .expect("our schemas parse");
                let plan = Plan::new(&d);
                (d, plan)
            })
            .collect()
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, message)) = data.split_first() else {
        return;
    };
    let all = schemas();
    let (descriptor, plan) = &all[usize::from(pick) % all.len()];
    let mut out = Vec::new();
    if plan.write_json(message, &mut out) {
        let reference = DynamicMessage::decode(descriptor.clone(), message)
            .expect("the direct path ran on bytes prost-reflect cannot decode");
        let expected = serde_json::to_vec(&reference).expect("the direct path ran on a message without a JSON form");
        assert_eq!(String::from_utf8_lossy(&out), String::from_utf8_lossy(&expected));
    } else {
        assert!(out.is_empty());
    }
});
