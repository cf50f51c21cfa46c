//! Recording: MCAP files over the `mcap` crate — the episode writer used by the farm, and the readers used by
//! inspect, doctor, recover, cat and convert. Errors carry the file path and, where it applies, the byte offset.

pub mod reader;
pub(crate) mod rewriter;
pub mod rosbag2;
pub mod salvage;
pub mod writer;

/// `mcap::parse_record` for bytes from anywhere: mcap 0.26 slices an Attachment body without checking that its
/// CRC field fits after the declared name and media type, and panics on such a record (found by fuzzing
/// `read_path`). This checks that layout first and returns `UnexpectedEof` instead; every other record goes
/// straight through.
pub fn parse_record(opcode: u8, body: &[u8]) -> mcap::McapResult<mcap::records::Record<'_>> {
    if opcode == mcap::records::op::ATTACHMENT && !attachment_fits(body) {
        return Err(mcap::McapError::UnexpectedEof);
    }
    mcap::parse_record(opcode, body)
}

/// Whether an Attachment body holds its fixed fields, both strings, the data length and a CRC after them:
/// log_time u64, create_time u64, name (u32 length + bytes), media_type (u32 length + bytes), data_len u64,
/// data, crc u32.
fn attachment_fits(body: &[u8]) -> bool {
    let string_end = |at: usize| -> Option<usize> {
        let len = body.get(at..at.checked_add(4)?)?;
        let len = usize::try_from(u32::from_le_bytes(len.try_into().ok()?)).ok()?;
        at.checked_add(4)?.checked_add(len)
    };
    let header_end = string_end(16)
        .and_then(string_end)
        .and_then(|at| at.checked_add(8));
    header_end
        .and_then(|end| end.checked_add(4))
        .is_some_and(|end| end <= body.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn attachment(name: &str, media: &str, data: &[u8]) -> Vec<u8> {
        let mut body = Vec::new();
        body.extend(1u64.to_le_bytes());
        body.extend(2u64.to_le_bytes());
        for s in [name, media] {
            body.extend(u32::try_from(s.len()).unwrap().to_le_bytes());
            body.extend(s.as_bytes());
        }
        body.extend(u64::try_from(data.len()).unwrap().to_le_bytes());
        body.extend(data);
        body.extend(0u32.to_le_bytes());
        body
    }

    #[test]
    fn a_whole_attachment_parses_and_a_cut_one_is_an_error_not_a_panic() {
        let body = attachment("a.txt", "text/plain", b"hello");
        assert!(matches!(
            parse_record(mcap::records::op::ATTACHMENT, &body),
            Ok(mcap::records::Record::Attachment { .. })
        ));
        // Every cut: mcap itself panics on some of these (the CRC slice starts past the end).
        for cut in 0..body.len() {
            assert!(
                parse_record(mcap::records::op::ATTACHMENT, &body[..cut]).is_err(),
                "cut {cut}"
            );
        }
        // A name length pointing past the end.
        let mut long = body.clone();
        long[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(parse_record(mcap::records::op::ATTACHMENT, &long).is_err());
    }
}
