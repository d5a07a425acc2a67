//! Recordings as `shapeservo replay` reads them: any bytes are a list of messages or an
//! error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = shapeservo_deploy::record::read_recording(data);
});
