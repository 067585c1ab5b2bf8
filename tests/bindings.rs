//! Dispatches name their buffers by the shaders' binding names, checked against naga's
//! reflection: a swapped, missing or unknown buffer, or a parameter block of the wrong size,
//! is an error that names the shader, the entry point and the binding.

mod common;

use lightglue_wgpu::gpu::{read, write, Recorder, RecorderState};
use lightglue_wgpu::{shader, Error};

/// The compaction's gather (`shaders/matcher/compact.wgsl`), whose uniform block is 32 bytes.
type Params = [u32; 8];

#[test]
fn swapped_buffers_are_a_named_error() {
    let gpu = common::gpu();
    let gather = gpu
        .pipelines()
        .get::<Params>(&shader!("matcher/compact"), "gather", &[])
        .unwrap();
    let buf = |name| gpu.storage(name, 1024).unwrap();
    let (keep, pos, x, enc, ind) = (buf("keep"), buf("pos"), buf("x"), buf("enc"), buf("ind"));
    let (x2, enc2, ind2, prune) = (buf("x2"), buf("enc2"), buf("ind2"), buf("prune"));
    let good = [
        read("x_in", &x),
        read("enc_in", &enc),
        read("ind_in", &ind),
        read("pos_in", &pos),
        write("x_out", &x2),
        write("enc_out", &enc2),
        write("ind_out", &ind2),
        write("prune", &prune),
    ];
    let run = |binds: &[lightglue_wgpu::gpu::Bind]| {
        let mut cache = RecorderState::default();
        let mut rec = Recorder::new(&gpu, &mut cache, "bindings test");
        rec.dispatch(&gather, &[4u32, 0, 0, 0, 0, 0, 0, 0], binds, [1, 1, 1]);
        rec.submit().map(|_| ())
    };
    run(&good).unwrap();
    // Any order is the same dispatch.
    let mut reversed = good;
    reversed.reverse();
    run(&reversed).unwrap();

    let expect = |binds: &[lightglue_wgpu::gpu::Bind], binding: &str, says: &str| match run(binds) {
        Err(e @ Error::Binding { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("shaders/matcher/compact.wgsl:gather")
                    && msg.contains(&format!("`{binding}`"))
                    && msg.contains(says),
                "{msg}"
            );
        }
        other => panic!("expected a binding error for `{binding}`, got {other:?}"),
    };
    // An input and an output swapped: the output is bound read-only.
    let mut swapped = good;
    swapped[0] = read("x_in", &x2);
    swapped[4] = write("x_out", &x);
    run(&swapped).unwrap(); // swapped buffers under the right names are the caller's choice…
    let mut swapped_names = good;
    swapped_names[0] = read("x_out", &x);
    swapped_names[4] = write("x_in", &x2);
    expect(&swapped_names, "x_in", "only reads"); // …swapped names are not.
    expect(&good[..7], "prune", "0 buffers");
    let mut twice = good.to_vec();
    twice.push(read("pos_in", &keep));
    expect(&twice, "pos_in", "2 buffers");
    // The scan's keep mask, which the gather does not read.
    let mut unknown = good.to_vec();
    unknown.push(read("keep", &keep));
    expect(&unknown, "keep", "no such binding");
}

#[test]
fn parameter_blocks_must_match_the_shader() {
    let gpu = common::gpu();
    let err = gpu
        .pipelines()
        .get::<[u32; 3]>(&shader!("matcher/compact"), "gather", &[])
        .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("32 bytes in WGSL") && msg.contains("12"),
        "{msg}"
    );
}
