//! `plan serve`: the planner as an HTTP service for a cell controller (axum on tokio).
//! The models and templates load once; each `POST /plan` decodes its photo and plans it
//! on the blocking pool, and answers what `plan --out` writes, or a 4xx with
//! `{"error": "<plan's one-line message>"}`.

use crate::cli::{Format, ServeArgs};
use anyhow::Context;
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use nalgebra::Matrix4;
use planner::pipeline::Planner;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

/// What every request shares.
struct Service {
    args: ServeArgs,
    planner: Planner,
    /// The camera file's `T_flange_cam`, for a camera on the flange: each request's
    /// `flange_pose` places it.
    flange_cam: Option<Matrix4<f64>>,
    /// `--flange-pose`, the pose a request without one is planned at.
    default_flange: Option<Matrix4<f64>>,
    load_ms: f64,
}

/// A refusal: its status and plan's one-line message.
struct Refusal(StatusCode, String);

impl IntoResponse for Refusal {
    fn into_response(self) -> Response {
        let body = serde_json::json!({ "error": self.1 }).to_string() + "\n";
        (self.0, [(header::CONTENT_TYPE, "application/json")], body).into_response()
    }
}

/// Loads the models, binds `--listen`, serves until SIGTERM or Ctrl-C, then finishes the
/// requests in flight.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let t_load = Instant::now();
    let flange_cam = match &args.setup.camera {
        Some(p) => formats::io::read_json::<formats::camera::CameraFile>(p)?
            .t_flange_cam
            .map(|t| Matrix4::from_fn(|i, j| t[i][j])),
        None => None,
    };
    let default_flange = args.setup.flange_pose.as_deref().map(crate::read_matrix4).transpose()?;
    // A camera on the flange with no --flange-pose: set up at the identity, and each
    // request must give its pose.
    let camera = match (&args.setup.camera, flange_cam.is_some() && default_flange.is_none()) {
        (Some(p), true) => formats::camera::read_camera(p, Some(&Matrix4::identity()))?,
        _ => crate::camera(&args.setup)?,
    };
    let planner = crate::setup(&args.setup, camera)?;
    let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
    let limit = args.max_body;
    let quiet = args.quiet;
    let listen = args.listen.clone();
    let service = Arc::new(Service { args, planner, flange_cam, default_flange, load_ms });
    let app = Router::new()
        .route("/health", get(health))
        .route("/plan", post(plan))
        .with_state(service)
        .layer(DefaultBodyLimit::max(limit));
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the runtime")?;
    rt.block_on(async move {
        let listener =
            tokio::net::TcpListener::bind(&listen).await.with_context(|| format!("listening on {listen}"))?;
        let addr = listener.local_addr().context("the address listened on")?;
        // The first line says where: a caller that asked for port 0 reads it.
        eprintln!("plan serve: listening on http://{addr} (models loaded in {load_ms:.0} ms)");
        axum::serve(listener, app).with_graceful_shutdown(shutdown()).await.context("serving")?;
        if !quiet {
            eprintln!("plan serve: stopped");
        }
        anyhow::Ok(())
    })
}

/// SIGTERM or Ctrl-C.
async fn shutdown() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = term => {},
    }
}

/// `GET /health`: the service is up, and what it plans with.
async fn health(State(s): State<Arc<Service>>) -> Response {
    let body = serde_json::json!({
        "status": "ok",
        "model": matches!(s.planner.segmentation, planner::pipeline::Segmentation::Learned(_)),
        "templates": s.planner.library.templates.len(),
        "camera": [s.planner.camera.width, s.planner.camera.height],
        "load_ms": s.load_ms,
    });
    ([(header::CONTENT_TYPE, "application/json")], body.to_string() + "\n").into_response()
}

/// `POST /plan`.
async fn plan(
    State(s): State<Arc<Service>>,
    query: Result<Query<HashMap<String, String>>, QueryRejection>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, Refusal> {
    let Query(q) = query.map_err(|e| Refusal(StatusCode::BAD_REQUEST, e.body_text()))?;
    let body = body.map_err(|e| {
        let msg = if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            format!("the photo is over {} bytes (plan serve --max-body)", s.args.max_body)
        } else {
            e.body_text()
        };
        Refusal(e.status(), msg)
    })?;
    let t0 = Instant::now();
    let task = tokio::task::spawn_blocking(move || plan_blocking(&s, &q, &body));
    let (text, format) = task.await.map_err(|e| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))??;
    let kind = match format {
        Format::Json => "application/json",
        Format::Csv => "text/csv",
        Format::RosYaml => "application/yaml",
    };
    let ms = format!("{:.1}", t0.elapsed().as_secs_f64() * 1e3);
    Ok(([(header::CONTENT_TYPE, kind.to_owned()), (header::HeaderName::from_static("x-plan-ms"), ms)], text)
        .into_response())
}

/// One request's plan, on the blocking pool: its text and format, or the refusal.
fn plan_blocking(s: &Service, q: &HashMap<String, String>, body: &[u8]) -> Result<(String, Format), Refusal> {
    let bad = |m: String| Refusal(StatusCode::BAD_REQUEST, m);
    if let Some(k) = q.keys().find(|k| !matches!(k.as_str(), "name" | "format" | "flange_pose")) {
        return Err(bad(format!("unknown query parameter {k:?} (name, format, flange_pose)")));
    }
    let name = q.get("name").map_or("request", String::as_str);
    let format = match q.get("format").map(String::as_str) {
        None => s.args.setup.format,
        Some(f) => {
            clap::ValueEnum::from_str(f, false).map_err(|_| bad(format!("format={f:?}: json, csv or ros-yaml")))?
        }
    };
    let flange = match q.get("flange_pose") {
        Some(v) => Some(flange_pose(v).map_err(|e| bad(format!("flange_pose: {e:#}")))?),
        None => s.default_flange,
    };
    let placed;
    let planner = match (s.flange_cam, flange) {
        (Some(t), Some(f)) => {
            let mut p = s.planner.clone();
            p.camera.t_base_cam = f * t;
            placed = p;
            &placed
        }
        (Some(_), None) => {
            return Err(bad(
                "the camera is on the flange (T_flange_cam): give the flange's pose, ?flange_pose= 16 numbers".into(),
            ));
        }
        (None, Some(_)) if q.contains_key("flange_pose") => {
            return Err(bad("flange_pose given, but the camera is fixed (T_base_cam)".into()));
        }
        (None, _) => &s.planner,
    };
    let one_line = |e: anyhow::Error| format!("{e:#}");
    let img = crate::decode(name, body, &planner.camera).map_err(|e| bad(one_line(e)))?;
    match crate::plan_file(&s.args.setup, planner, name, &img, format, s.load_ms) {
        Ok((_, _, text)) => Ok((text, format)),
        Err(e) => {
            let refused = e.chain().any(|c| c.downcast_ref::<planner::PlanError>().is_some());
            let status = if refused { StatusCode::UNPROCESSABLE_ENTITY } else { StatusCode::INTERNAL_SERVER_ERROR };
            let msg = one_line(e);
            if !s.args.quiet {
                eprintln!("plan serve: {msg}");
            }
            Err(Refusal(status, msg))
        }
    }
}

/// A flange pose from 16 comma-separated numbers, row-major, mm; checked rigid.
fn flange_pose(v: &str) -> anyhow::Result<Matrix4<f64>> {
    let nums: Vec<f64> = v
        .split(',')
        .map(|x| x.trim().parse::<f64>().with_context(|| format!("{x:?} is not a number")))
        .collect::<anyhow::Result<_>>()?;
    if nums.len() != 16 {
        anyhow::bail!("{} numbers, not 16 (a 4x4 matrix, row-major)", nums.len());
    }
    crate::rigid(Matrix4::from_row_slice(&nums))
}
