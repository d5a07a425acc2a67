//! Model package files as an operator pushes them: any bytes are a package or a typed
//! error, never a panic. Random bytes rarely carry a valid SHA-256, so each input is also
//! tried as a package body with its checksum appended, which reaches the metadata and
//! weights parsers; weights that parse are loaded into the network they describe.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sha2::{Digest, Sha256};
use shapeservo_gpu_predictor::ModelPackage;
use shapeservo_gpu_predictor::model::SpnNet;
use shapeservo_gpu_predictor::package::decode_weights_into;

fn try_package(bytes: &[u8]) {
    let Ok(package) = ModelPackage::from_bytes(bytes) else { return };
    let again = package.to_bytes().expect("a parsed package serialises");
    assert_eq!(ModelPackage::from_bytes(&again).expect("and parses again"), package);
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let _net = SpnNet::for_config(&vs.root(), &package.metadata.config);
    let _ = decode_weights_into(&package.weights, &vs);
}

fuzz_target!(|data: &[u8]| {
    try_package(data);
    let mut sealed = data.to_vec();
    sealed.extend_from_slice(&Sha256::digest(data));
    try_package(&sealed);
});
