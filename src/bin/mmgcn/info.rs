//! `mmgcn info`: adapters, the chosen one and why, its features and limits.

use std::process::ExitCode;

use mmgcn::device::{Context, OPTIONAL_FEATURES};

use crate::DeviceArgs;

pub fn run(args: &DeviceArgs) -> mmgcn::Result<ExitCode> {
    let adapters = Context::list_adapters();
    println!("adapters ({}):", adapters.len());
    for (i, a) in adapters.iter().enumerate() {
        println!(
            "  [{i}] {:<40} backend {:<7} type {:<13} driver {} {}",
            a.name,
            format!("{:?}", a.backend),
            format!("{:?}", a.device_type),
            a.driver,
            a.driver_info
        );
    }
    let Some(choice) = args.choice() else {
        println!(
            "chosen: the CPU reference executor (--device cpu): plain Rust, f64 accumulation, no wgpu"
        );
        return Ok(ExitCode::SUCCESS);
    };
    let ctx = Context::new(&choice)?;
    println!("chosen: {} ({})", ctx.adapter(), ctx.reason());
    let f = ctx.features();
    let named = [
        ("SHADER_F16", wgpu::Features::SHADER_F16),
        ("SUBGROUP", wgpu::Features::SUBGROUP),
        ("TIMESTAMP_QUERY", wgpu::Features::TIMESTAMP_QUERY),
        (
            "TIMESTAMP_QUERY_INSIDE_ENCODERS",
            wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS,
        ),
    ];
    debug_assert_eq!(
        named
            .iter()
            .fold(wgpu::Features::empty(), |a, (_, x)| a | *x),
        OPTIONAL_FEATURES
    );
    let names: Vec<String> = named
        .iter()
        .map(|(n, x)| format!("{n} {}", if f.contains(*x) { "yes" } else { "no" }))
        .collect();
    println!(
        "optional features (enabled when present, never required): {}",
        names.join(", ")
    );
    let l = ctx.limits();
    println!("limits:");
    println!(
        "  max_storage_buffer_binding_size     {} ({} MiB)",
        l.max_storage_buffer_binding_size,
        l.max_storage_buffer_binding_size >> 20
    );
    println!(
        "  max_buffer_size                     {} ({} MiB)",
        l.max_buffer_size,
        l.max_buffer_size >> 20
    );
    println!(
        "  max_compute_workgroup_storage_size  {}",
        l.max_compute_workgroup_storage_size
    );
    println!(
        "  max_compute_invocations_per_workgroup {}",
        l.max_compute_invocations_per_workgroup
    );
    println!(
        "  max_compute_workgroup_size          ({}, {}, {})",
        l.max_compute_workgroup_size_x,
        l.max_compute_workgroup_size_y,
        l.max_compute_workgroup_size_z
    );
    println!(
        "  max_compute_workgroups_per_dimension {}",
        l.max_compute_workgroups_per_dimension
    );
    println!(
        "  max_storage_buffers_per_shader_stage {}",
        l.max_storage_buffers_per_shader_stage
    );
    println!(
        "  max_immediate_size                  {}",
        l.max_immediate_size
    );
    Ok(ExitCode::SUCCESS)
}
