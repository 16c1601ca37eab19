use smartrefine::gpu::{
    AdapterRequirement, adapter,
    context::{GpuContext, Requirements},
};
use std::time::Instant;
use wgpu::util::DeviceExt;

fn main() {
    let needs = Requirements {
        storage_buffers_per_stage: 4,
        uniform_buffers_per_stage: 1,
        workgroup_storage_bytes: 16384,
        invocations_per_workgroup: 64,
        uniform_binding_bytes: 65536,
    };
    let _ = adapter::list();
    let ctx = GpuContext::open(AdapterRequirement::Any, &needs).unwrap();
    if std::env::var_os("LIMITS").is_some() {
        println!("{:#?}", ctx.limits);
        return;
    }
    let path = std::env::args().nth(1).unwrap();
    let groups: u32 = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(100);
    let src = std::fs::read_to_string(&path).unwrap();
    let t0 = Instant::now();
    let module = ctx
        .device
        .create_shader_module(wgpu::ShaderModuleDescriptor {
            label: None,
            source: wgpu::ShaderSource::Wgsl(src.into()),
        });
    let pipeline = ctx
        .device
        .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: None,
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
    let w: Vec<f32> = (0..16384)
        .map(|i| ((i * 7919) % 1000) as f32 * 1e-4)
        .collect();
    let ubo = ctx
        .device
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: None,
            contents: bytemuck::cast_slice(&w[..16384]),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::STORAGE,
        });
    let out = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: (groups as u64) * 64 * 64 * 4,
        usage: wgpu::BufferUsages::STORAGE,
        mapped_at_creation: false,
    });
    let layout = pipeline.get_bind_group_layout(0);
    let bg = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &ubo,
                    offset: 0,
                    size: wgpu::BufferSize::new(65536),
                }),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: out.as_entire_binding(),
            },
        ],
    });
    for rep in 0..3 {
        let t = Instant::now();
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        {
            let mut p = enc.begin_compute_pass(&Default::default());
            p.set_pipeline(&pipeline);
            p.set_bind_group(0, &bg, &[]);
            p.dispatch_workgroups(groups, 1, 1);
        }
        ctx.queue.submit([enc.finish()]);
        ctx.wait().unwrap();
        let dt = t.elapsed().as_secs_f64();
        // 3 matvecs of 64x64 per lane
        let macs = groups as f64 * 64.0 * 3.0 * 4096.0;
        println!(
            "{path} rep {rep}: {:.1} ms, {:.2} GFLOP/s (first incl. compile {:.1} ms)",
            dt * 1e3,
            2.0 * macs / dt / 1e9,
            t0.elapsed().as_secs_f64() * 1e3
        );
    }
}
