//! Compiles `schemas/*.proto` with protox (pure Rust, no `protoc`) into prost types, and keeps the binary
//! `FileDescriptorSet` (with every imported file) so that it can be embedded in MCAP schema records.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protos = ["schemas/snakefarm/gait_command.proto"];
    for p in &protos {
        println!("cargo:rerun-if-changed={p}");
    }
    let file_descriptors = protox::compile(protos, ["schemas"])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    let descriptor_path = out_dir.join("snakefarm_descriptor.bin");
    std::fs::write(
        &descriptor_path,
        prost::Message::encode_to_vec(&file_descriptors),
    )?;
    prost_build::Config::new()
        .compile_well_known_types()
        .extern_path(".google.protobuf", "::prost_types")
        .skip_protoc_run()
        .compile_fds(file_descriptors)?;
    Ok(())
}
