// Inspection outputs of the pointcloud stage (optional, per frame): the full cleaned cloud as a
// PLY or PCD file (PCL IO, binary, fields x y z rgb) and a PNG preview of the sampled cloud in
// three orthographic views, for eyeballing and for the validation report.
//
//   std::string dir = stage_dir + "/inspect/" + SafeFileName(ordinal, ep.id);
//   LASTCOT_ASSIGN_OR_RETURN(std::string ply, EncodeCloudFile(frame.cleaned, CloudFormat::kPly, tmp));
//   LASTCOT_ASSIGN_OR_RETURN(std::string png, RenderPreviewPng(frame.sample, opts.crop));
#pragma once

#include <optional>
#include <string>

#include "pipeline/status.h"
#include "stages/pointcloud/options.h"
#include "stages/pointcloud/pointcloud.h"

namespace lastcot::pointcloud {

// A single, safe path component for an episode: "<ordinal:05d>_<id>" with every character
// outside [A-Za-z0-9._-] replaced by '_' and any ".." collapsed, at most 120 characters. Never
// empty, never "." or "..", never contains '/', so it cannot escape the folder it is joined to;
// the ordinal keeps ids that sanitise alike ("a/b", "a_b") apart.
std::string SafeFileName(int64_t ordinal, const std::string& id);

// The cloud encoded as a binary PLY or PCD file by pcl::io (float32 x y z, packed rgb).
// `scratch_path` is where PCL writes it first (pcl::io writes only to files); it is removed.
Result<std::string> EncodeCloudFile(const Cloud& cloud, CloudFormat format,
                                    const std::string& scratch_path);

// PNG (3 panels of 200 x 200 px): top (x right, y up, seen from +z), front (y right, z up, seen
// from +x, where RLBench's front camera stands), side (x right, z up, seen from -y). Only real
// points (mask 1) are drawn, 2 x 2 px in their colour, nearer ones on top. Panel extent: the crop
// box when given, else the points' bounding box; equal scale on both axes of a panel.
Result<std::string> RenderPreviewPng(const SampledCloud& sample,
                                     const std::optional<CropBox>& crop);

}  // namespace lastcot::pointcloud
