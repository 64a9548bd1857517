"""Generated controller code for PLC import (C, IEC 61131-3 ST, Siemens SCL, PLCopen XML, ONNX)."""
