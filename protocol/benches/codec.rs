//! Encoding and decoding a 64-point observation, the message every camera frame produces.

use criterion::{Criterion, criterion_group, criterion_main};
use shapeservo_protocol::{Observation, decode, encode, samples};
use std::hint::black_box;

fn codec(c: &mut Criterion) {
    let obs = samples::observation(64, 18);
    let bytes = encode(&obs).expect("sample is valid");
    let mut group = c.benchmark_group("observation_64pt");
    group.throughput(criterion::Throughput::Bytes(bytes.len() as u64));
    group.bench_function("encode", |b| b.iter(|| encode(black_box(&obs))));
    group.bench_function("decode", |b| {
        b.iter(|| decode::<Observation>(black_box(&bytes)))
    });
    group.finish();
}

criterion_group!(benches, codec);
criterion_main!(benches);
