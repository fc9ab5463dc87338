// pp_camera_encoder: captures the cell's cameras, runs the ViT, publishes
// PatchFeatures.
//
//   pp_camera_encoder --config deploy/camera_encoder.pbtxt [--set field.path=value]...

#include "camera_encoder.pb.h"
#include "pp/camera_encoder/service.hpp"
#include "pp/service/main.hpp"

int main(int argc, char** argv) {
  return pp::service::service_main<pp::config::CameraEncoderConfig, pp::camera_encoder::EncoderService>(
      argc, argv, "pp_camera_encoder", "camera_encoder");
}
