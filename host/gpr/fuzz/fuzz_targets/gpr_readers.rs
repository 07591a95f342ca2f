//! Any bytes as a DZT file, and as a DT1 file under an HD whose trace and point counts come
//! from the input: an error or a line, never a panic; a line's sizes always add up.
#![no_main]

use groundenc_gpr::formats::{dt1, dzt};
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fn check(line: &groundenc_gpr::GprLine) {
    assert_eq!(line.samples.len(), line.traces() * line.samples_per_trace * line.channels);
    assert!(line.positions_m.is_empty() || line.positions_m.len() == line.traces());
}

fuzz_target!(|data: &[u8]| {
    if let Ok(line) = dzt::parse(data, Path::new("fuzz.DZT")) {
        check(&line);
    }
    let [traces, points, rest @ ..] = data else { return };
    let hd = format!(
        "NUMBER OF TRACES = {}\nNUMBER OF PTS/TRC = {}\nTOTAL TIME WINDOW = 50\nSTARTING POSITION = 0\nFINAL POSITION = 3\nPOSITION UNITS = ft\n",
        traces, points
    );
    if let Ok(line) = dt1::parse(rest, Path::new("fuzz.DT1"), &hd, Path::new("fuzz.HD")) {
        check(&line);
    }
});
