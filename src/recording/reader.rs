//! Recording reader: any MCAP file → records and messages (being written).
