// A Pinocchio model from pinocchio.Model.saveToString()'s text (model_text.cpp).
#pragma once

#include <string>

#include <pinocchio/multibody/model.hpp>

namespace rs_ocp {
pinocchio::Model model_from_text(const std::string& text);
}  // namespace rs_ocp
