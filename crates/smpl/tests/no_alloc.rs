//! Steady-state calls allocate nothing: a counting global allocator watches repeated
//! forward + vjp calls with a reused workspace.
//!
//! The calls run on a rayon worker (inside `rayon::scope`): a call from outside the pool
//! hands its first job to rayon's global injector queue, which allocates one small block per
//! 63 such calls. That is rayon's own amortised cost, not this crate's buffers.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace, SMPLH_EXTRA_VERTEX_IDS};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steady_state_forward_and_vjp_do_not_allocate() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/full_model.npz");
    let model =
        BodyModel::from_npz(path).unwrap().with_extra_keypoints(&SMPLH_EXTRA_VERTEX_IDS).unwrap();
    let (nv, nj) = (model.num_vertices(), model.num_output_joints());
    for batch in [1usize, 5] {
        let betas = vec![0.3f32; batch * 10];
        let pose: Vec<f32> = (0..batch * 72).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect();
        let transl = vec![0.1f32; batch * 3];
        let gv = vec![0.5f32; batch * nv * 3];
        let gj = vec![0.25f32; batch * nj * 3];
        let input = ForwardInput::new(batch, &betas, Pose::Full(&pose)).with_transl(&transl);
        let mut ws = Workspace::new();
        let run = |ws: &mut Workspace| {
            model.forward(&input, ws).unwrap();
            model.vjp(ws, Some(&gv), Some(&gj)).unwrap();
            model.vjp(ws, Some(&gv), None).unwrap();
        };
        let (before, after) = rayon::scope(|_| {
            // The first calls size the workspace and warm up rayon's job queues.
            for _ in 0..5 {
                run(&mut ws);
            }
            let before = ALLOCS.load(Ordering::Relaxed);
            for _ in 0..20 {
                run(&mut ws);
            }
            (before, ALLOCS.load(Ordering::Relaxed))
        });
        assert_eq!(
            after - before,
            0,
            "batch {batch}: {} allocations in steady state",
            after - before
        );
    }
}
