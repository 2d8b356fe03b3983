//! The HTTP side: the page, the scene, the newest frame, and a WebSocket feed of frames.
//!
//! The frames come from a [`tokio::sync::watch`] channel that the frame ticker fills (at
//! `--fps`); each WebSocket client sends the newest frame whenever it changes and skips
//! the ones it was too slow for, so a slow browser never holds anything up.

use std::sync::Arc;

use axum::Router;
use axum::extract::State;
use axum::extract::ws::{Message as WsMessage, WebSocket, WebSocketUpgrade};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use tokio::sync::watch;

use crate::model::Scene;

/// The page, embedded in the binary (no build step).
pub const PAGE: &str = include_str!("page.html");

/// What the handlers share.
#[derive(Clone)]
pub struct AppState {
    /// The static scene, as JSON.
    pub scene: Arc<String>,
    /// The newest frame, as JSON (empty before the first).
    pub frames: watch::Receiver<Arc<String>>,
}

/// The routes: `/` the page, `/scene.json`, `/frame.json` (the newest frame), `/ws` (the feed:
/// the scene first, then every frame).
pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/scene.json", get(scene))
        .route("/frame.json", get(frame))
        .route("/ws", get(ws))
        .with_state(state)
}

async fn page() -> Response {
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], PAGE).into_response()
}

fn json(body: String) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], body).into_response()
}

async fn scene(State(s): State<AppState>) -> Response {
    json(s.scene.as_ref().clone())
}

async fn frame(State(s): State<AppState>) -> Response {
    let f = s.frames.borrow().clone();
    if f.is_empty() {
        return (StatusCode::SERVICE_UNAVAILABLE, "no frame yet").into_response();
    }
    json(f.as_ref().clone())
}

async fn ws(State(s): State<AppState>, upgrade: WebSocketUpgrade) -> Response {
    upgrade.on_upgrade(move |socket| feed(socket, s))
}

/// Sends the scene, then each new frame, until the client goes or the feed ends.
async fn feed(mut socket: WebSocket, s: AppState) {
    let mut frames = s.frames.clone();
    let scene = format!("{{\"scene\":{}}}", s.scene);
    if socket.send(WsMessage::Text(scene.into())).await.is_err() {
        return;
    }
    loop {
        tokio::select! {
            changed = frames.changed() => {
                if changed.is_err() {
                    break;
                }
                let f = frames.borrow_and_update().clone();
                if f.is_empty() {
                    continue;
                }
                let text = format!("{{\"frame\":{f}}}");
                if socket.send(WsMessage::Text(text.into())).await.is_err() {
                    break;
                }
            }
            incoming = socket.recv() => match incoming {
                // The page sends nothing; a close or an error ends the feed.
                Some(Ok(WsMessage::Close(_))) | Some(Err(_)) | None => break,
                Some(Ok(_)) => {}
            },
        }
    }
}

/// The scene as JSON.
///
/// # Errors
/// Never in practice (the scene is plain numbers and strings); an error of `serde_json`
/// otherwise.
pub fn scene_json(scene: &Scene) -> serde_json::Result<String> {
    serde_json::to_string(scene)
}
