//! The bind groups of every kernel over the backend's current buffers, rebuilt only when a
//! buffer was replaced (its generation changed).

use super::backend::Kernels;
use super::buffers::BatchBuffers;
use super::context::GpuContext;

pub struct BindGroups {
    /// `BatchBuffers::generation` these groups were built for.
    pub generation: u64,
    pub start: wgpu::BindGroup,
    pub anchors: wgpu::BindGroup,
    /// One per attend kernel (`AttendKernels::all`).
    pub attend: Vec<wgpu::BindGroup>,
    pub update: wgpu::BindGroup,
    pub head: wgpu::BindGroup,
}

impl BindGroups {
    pub fn new(
        ctx: &GpuContext,
        k: &Kernels,
        b: &BatchBuffers,
        main: &wgpu::Buffer,
        neighbour: &wgpu::Buffer,
    ) -> Self {
        let params = b.params.buffer();
        Self {
            generation: b.generation,
            start: k.start.bind(
                ctx,
                &[
                    params,
                    main,
                    b.embed.buffer(),
                    b.x.buffer(),
                    b.h.buffer(),
                    b.scores.buffer(),
                    main,
                ],
            ),
            anchors: k.anchors.bind(
                ctx,
                &[
                    params,
                    b.active.buffer(),
                    b.traj.buffer(),
                    b.scenes.buffer(),
                    b.anchors.buffer(),
                ],
            ),
            attend: k
                .attend
                .all()
                .into_iter()
                .map(|kernel| {
                    kernel.bind(
                        ctx,
                        &[
                            params,
                            main,
                            neighbour,
                            b.lanes.buffer(),
                            b.scenes.buffer(),
                            b.anchors.buffer(),
                            b.x.buffer(),
                            b.attended.buffer(),
                            b.edges.buffer(),
                            main,
                        ],
                    )
                })
                .collect(),
            update: k.update.bind(
                ctx,
                &[
                    params,
                    main,
                    b.active.buffer(),
                    b.attended.buffer(),
                    b.x.buffer(),
                    b.traj.buffer(),
                    b.scale.buffer(),
                    main,
                ],
            ),
            head: k.head.bind(
                ctx,
                &[
                    params,
                    main,
                    b.active.buffer(),
                    b.x.buffer(),
                    b.h.buffer(),
                    b.pi.buffer(),
                    b.scores.buffer(),
                    main,
                ],
            ),
        }
    }
}
