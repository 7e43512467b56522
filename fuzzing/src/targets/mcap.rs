//! `dataset recover` on whatever file it is given: a killed recorder's MCAP, or garbage.

/// The file's bytes. What recovery writes must recover again to the same messages.
pub fn recover(data: &[u8]) {
    let dir = crate::scratch::fresh();
    let (input, output, again) = (dir.join("in.mcap"), dir.join("out.mcap"), dir.join("again.mcap"));
    std::fs::write(&input, data).expect("scratch is writable");
    let Ok(first) = record::mcap_log::recover(&input, &output) else { return };
    let second = record::mcap_log::recover(&output, &again).expect("what recover writes is a finished MCAP");
    assert_eq!(second.messages, first.messages, "a recovered file lost messages on a second recovery");
    assert!(second.input_complete, "what recover writes is not complete");
}
