//! Bytes from a UR controller, fed to the package reader in pieces as a socket delivers
//! them: every package is a value or a typed error, never a panic, and a setup reply's
//! recipe decodes the data packages that follow it the same way.
#![no_main]

use libfuzzer_sys::fuzz_target;
use shapeservo_edge_robot::rtde::wire::{
    self, ControllerVersion, FieldType, PackageBuffer, Recipe, TextMessage, decode_accepted, decode_setup_reply,
};

fuzz_target!(|data: &[u8]| {
    // The first byte sets the piece size; the rest is the stream.
    let Some((&piece, stream)) = data.split_first() else { return };
    let piece = usize::from(piece).max(1);
    let mut reader = PackageBuffer::new();
    let mut recipe: Option<Recipe> = None;
    for chunk in stream.chunks(piece) {
        reader.push(chunk);
        loop {
            let package = match reader.next_package() {
                Ok(Some(package)) => package,
                Ok(None) => break,
                // A malformed header ends the stream, as the client drops the link.
                Err(_) => return,
            };
            let p = &package.payload;
            match package.kind {
                wire::DATA_PACKAGE => {
                    if let Some(recipe) = &recipe
                        && let Ok(values) = recipe.decode_data(p)
                    {
                        assert_eq!(values.len(), recipe.types.len());
                        let again = recipe.encode_data(&values).expect("decoded values encode");
                        assert_eq!(&again, p, "a data package encodes back to its bytes");
                    }
                }
                wire::TEXT_MESSAGE => {
                    let _ = TextMessage::decode(p);
                }
                wire::GET_URCONTROL_VERSION => {
                    if let Ok(version) = ControllerVersion::decode(p) {
                        assert_eq!(ControllerVersion::decode(&version.encode()).expect("round trip"), version);
                    }
                }
                wire::CONTROL_PACKAGE_SETUP_OUTPUTS | wire::CONTROL_PACKAGE_SETUP_INPUTS => {
                    if let Ok((id, names)) = decode_setup_reply(p) {
                        let types: Option<Vec<FieldType>> = names.iter().map(|n| FieldType::from_name(n)).collect();
                        if let Some(types) = types {
                            let names = (0..types.len()).map(|i| format!("v{i}")).collect();
                            recipe = Some(Recipe { id, names, types });
                        }
                    }
                }
                _ => {
                    let _ = decode_accepted(p, "reply");
                }
            }
        }
    }
});
