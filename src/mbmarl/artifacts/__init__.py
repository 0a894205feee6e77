"""What a phase leaves on disk and the next one reads: data sets, parameter trees and the
atomic folders and JSON they are written in."""
